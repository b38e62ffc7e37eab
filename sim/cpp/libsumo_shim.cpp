// destine's C shim over libsumo; see libsumo_shim.h for the conventions.
//
// Every extern "C" function runs its body through guarded(), which catches
// libsumo::TraCIException (recoverable), every other std::exception and
// anything else (fatal), so no exception crosses the FFI boundary.

#include "libsumo_shim.h"

#include <libsumo/libsumo.h>

#include <algorithm>
#include <exception>
#include <fstream>
#include <iostream>
#include <mutex>
#include <set>
#include <sstream>
#include <streambuf>
#include <string>
#include <utility>
#include <vector>

namespace {

// A string list being built: bytes plus offsets, as destine_ls_strlist.
struct StrList {
    std::string data;
    std::vector<size_t> offsets{0};

    void clear() {
        data.clear();
        offsets.assign(1, 0);
    }
    void push(const std::string& s) {
        data += s;
        offsets.push_back(data.size());
    }
    void assign(const std::vector<std::string>& items) {
        clear();
        for (const std::string& s : items) {
            push(s);
        }
    }
    destine_ls_strlist view() const {
        return destine_ls_strlist{data.data(), offsets.data(), offsets.size() - 1};
    }
};

// Where SUMO's std::cout / std::cerr output goes while a simulation runs: the
// log file, plus the last few kilobytes in memory (for error messages).
class LogBuf : public std::streambuf {
public:
    explicit LogBuf(const std::string& path) : file_(path, std::ios::out | std::ios::trunc) {}

    bool is_open() const {
        return file_.is_open();
    }

    // What was written since the last take(), at most the last 16 KiB.
    std::string take() {
        std::lock_guard<std::mutex> lock(mutex_);
        std::string out;
        out.swap(recent_);
        return out;
    }

protected:
    int_type overflow(int_type ch) override {
        if (traits_type::eq_int_type(ch, traits_type::eof())) {
            return traits_type::not_eof(ch);
        }
        const char c = traits_type::to_char_type(ch);
        write(&c, 1);
        return ch;
    }
    std::streamsize xsputn(const char* s, std::streamsize n) override {
        write(s, static_cast<size_t>(n));
        return n;
    }
    int sync() override {
        std::lock_guard<std::mutex> lock(mutex_);
        file_.flush();
        return 0;
    }

private:
    void write(const char* s, size_t n) {
        std::lock_guard<std::mutex> lock(mutex_);
        if (file_.is_open()) {
            file_.write(s, static_cast<std::streamsize>(n));
            if (std::find(s, s + n, '\n') != s + n) {
                file_.flush();
            }
        }
        recent_.append(s, n);
        const size_t keep = 16 * 1024;
        if (recent_.size() > keep) {
            recent_.erase(0, recent_.size() - keep);
        }
    }

    std::mutex mutex_;
    std::ofstream file_;
    std::string recent_;
};

// The states of vehicles or persons, column by column.
struct Columns {
    std::vector<double> x, y, angle, speed, length, width;
    StrList ids, lanes, roads, classes, types;

    void clear() {
        for (std::vector<double>* v : {&x, &y, &angle, &speed, &length, &width}) {
            v->clear();
        }
        for (StrList* l : {&ids, &lanes, &roads, &classes, &types}) {
            l->clear();
        }
    }

    // One object's values, read before any is stored (see read_vehicle).
    void push(const std::string& id, const libsumo::TraCIPosition& p, double a, double s,
              double l, double w, const std::string& lane, const std::string& road,
              const std::string& cls, const std::string& type) {
        x.push_back(p.x);
        y.push_back(p.y);
        angle.push_back(a);
        speed.push_back(s);
        length.push_back(l);
        width.push_back(w);
        ids.push(id);
        lanes.push(lane);
        roads.push(road);
        classes.push(cls);
        types.push(type);
    }

    destine_ls_columns view() const {
        return destine_ls_columns{x.size(),   x.data(),      y.data(),      angle.data(),
                                  speed.data(), length.data(), width.data(),  ids.view(),
                                  lanes.view(), roads.view(),  classes.view(), types.view()};
    }
};

// The shim's one simulation (libsumo is a process-wide singleton).
struct State {
    bool loaded = false;
    bool started = false;
    std::set<std::string> followed;
    std::set<std::string> followed_persons;

    // Out-buffers: valid until the next call.
    std::string last_error;
    std::string str;
    StrList list;
    std::vector<double> doubles;
    std::vector<int32_t> ints;
    std::string chars;

    // The step view's columns.
    Columns vehicles, persons;
    StrList departed, arrived, teleporting, unreadable;
    StrList persons_departed, persons_arrived, persons_unreadable;

    // SUMO's console output, redirected while loaded.
    LogBuf* log = nullptr;
    std::streambuf* saved_cout = nullptr;
    std::streambuf* saved_cerr = nullptr;
};

State& state() {
    static State s;
    return s;
}

std::string to_string(destine_ls_str s) {
    if (s.ptr == nullptr || s.len == 0) {
        return std::string();
    }
    return std::string(s.ptr, s.len);
}

// A usage error of the shim itself: fatal.
struct ShimError : std::runtime_error {
    explicit ShimError(const std::string& what) : std::runtime_error(what) {}
};

template <typename F>
int32_t guarded(F&& body) {
    State& st = state();
    st.last_error.clear();
    try {
        body(st);
        return DESTINE_LS_OK;
    } catch (const libsumo::TraCIException& e) {
        st.last_error = e.what();
        return DESTINE_LS_RECOVERABLE;
    } catch (const std::exception& e) {
        st.last_error = e.what();
        if (st.last_error.empty()) {
            st.last_error = "unnamed C++ exception";
        }
        return DESTINE_LS_FATAL;
    } catch (...) {
        st.last_error = "unknown C++ exception (not a std::exception)";
        return DESTINE_LS_FATAL;
    }
}

void require_loaded(const State& st) {
    if (!st.loaded) {
        throw ShimError("no libsumo simulation is loaded");
    }
}

void restore_console(State& st) {
    if (st.log == nullptr) {
        return;
    }
    std::cout.flush();
    std::cerr.flush();
    std::cout.rdbuf(st.saved_cout);
    std::cerr.rdbuf(st.saved_cerr);
    delete st.log;
    st.log = nullptr;
}

// SUMO's own account of a failure: the "Error: ..." lines it wrote, else
// everything it wrote, else the exception's text.
std::string sumo_message(const std::string& written, const std::string& what) {
    std::istringstream in(written);
    std::string line, errors, all;
    bool in_error = false;
    while (std::getline(in, line)) {
        if (line.empty()) {
            continue;
        }
        const bool starts_error = line.rfind("Error:", 0) == 0;
        const bool continues = in_error && (line[0] == ' ' || line[0] == '\t');
        if (starts_error || continues) {
            errors += (errors.empty() ? "" : "\n") + line;
        }
        in_error = starts_error || continues;
        all += (all.empty() ? "" : "\n") + line;
    }
    std::string msg = !errors.empty() ? errors : all;
    if (what.empty() || what == "Process Error") {
        return msg.empty() ? std::string("sumo refused to load the scenario") : msg;
    }
    if (msg.find(what) != std::string::npos) {
        return msg;
    }
    return msg.empty() ? what : msg + "\n" + what;
}

// Read the 9 variables of one vehicle into the step columns (all read
// before any is stored, so a refusal leaves the columns aligned).
void read_vehicle(State& st, const std::string& id) {
    using V = libsumo::Vehicle;
    const libsumo::TraCIPosition p = V::getPosition(id);
    const double angle = V::getAngle(id);
    const double speed = V::getSpeed(id);
    const double length = V::getLength(id);
    const double width = V::getWidth(id);
    const std::string lane = V::getLaneID(id);
    const std::string road = V::getRoadID(id);
    const std::string cls = V::getVehicleClass(id);
    const std::string type = V::getTypeID(id);
    st.vehicles.push(id, p, angle, speed, length, width, lane, road, cls, type);
}

// The same for a person, and whether it rides a vehicle (then it is read,
// as the TCP subscription reads it, but not stored).
void read_person(State& st, const std::string& id) {
    using P = libsumo::Person;
    const libsumo::TraCIPosition p = P::getPosition(id);
    const double angle = P::getAngle(id);
    const double speed = P::getSpeed(id);
    const double length = P::getLength(id);
    const double width = P::getWidth(id);
    const std::string lane = P::getLaneID(id);
    const std::string road = P::getRoadID(id);
    const std::string cls = P::getVehicleClass(id);
    const std::string type = P::getTypeID(id);
    const std::string vehicle = P::getVehicle(id);
    if (vehicle.empty()) {
        st.persons.push(id, p, angle, speed, length, width, lane, road, cls, type);
    }
}

void clear_step(State& st) {
    st.vehicles.clear();
    st.persons.clear();
    for (StrList* l : {&st.departed, &st.arrived, &st.teleporting, &st.unreadable,
                       &st.persons_departed, &st.persons_arrived, &st.persons_unreadable}) {
        l->clear();
    }
}

// Read the followed objects, then the departed ones (following them), as
// the TCP client's subscription results and subscribe round trip do; one
// SUMO cannot read is listed with its reason.
template <typename Read>
void read_followed(State& st, std::set<std::string>& followed,
                   const std::vector<std::string>& departed, StrList& unreadable, Read read) {
    for (const std::string& id : followed) {
        try {
            read(st, id);
        } catch (const libsumo::TraCIException& e) {
            unreadable.push(id);
            unreadable.push(e.what());
        }
    }
    for (const std::string& id : departed) {
        if (followed.count(id) != 0) {
            continue;
        }
        try {
            read(st, id);
            followed.insert(id);
        } catch (const libsumo::TraCIException& e) {
            unreadable.push(id);
            unreadable.push(e.what());
        }
    }
}

[[noreturn]] void unknown_var(int32_t domain, int32_t var, const char* type) {
    std::ostringstream os;
    os << "the libsumo shim has no " << type << " getter for variable 0x" << std::hex << var
       << " of domain 0x" << domain;
    throw ShimError(os.str());
}

}  // namespace

extern "C" {

destine_ls_str destine_ls_last_error(void) {
    // Only reads a std::string: cannot throw.
    const State& st = state();
    return destine_ls_str{st.last_error.data(), st.last_error.size()};
}

int32_t destine_ls_load(const destine_ls_str* args, size_t n_args, destine_ls_str log_path) {
    return guarded([&](State& st) {
        if (st.loaded) {
            throw ShimError("a libsumo simulation is already loaded in this process");
        }
        std::vector<std::string> argv;
        argv.reserve(n_args);
        for (size_t i = 0; i < n_args; ++i) {
            argv.push_back(to_string(args[i]));
        }
        const std::string path = to_string(log_path);
        restore_console(st);
        st.log = new LogBuf(path);
        if (!st.log->is_open()) {
            delete st.log;
            st.log = nullptr;
            throw ShimError("could not create the SUMO log " + path);
        }
        std::cout.flush();
        std::cerr.flush();
        st.saved_cout = std::cout.rdbuf(st.log);
        st.saved_cerr = std::cerr.rdbuf(st.log);
        st.followed.clear();
        st.followed_persons.clear();
        st.started = false;
        try {
            libsumo::Simulation::load(argv);
        } catch (const std::exception& e) {
            std::cerr.flush();
            const std::string written = st.log->take();
            restore_console(st);
            throw libsumo::TraCIException(sumo_message(written, e.what()));
        } catch (...) {
            restore_console(st);
            throw;
        }
        st.log->take();
        if (!libsumo::Simulation::isLoaded()) {
            restore_console(st);
            throw libsumo::TraCIException("sumo loaded no network (nothing to simulate)");
        }
        st.loaded = true;
    });
}

int32_t destine_ls_close(void) {
    return guarded([&](State& st) {
        if (!st.loaded) {
            return;
        }
        st.loaded = false;
        st.followed.clear();
        st.followed_persons.clear();
        try {
            libsumo::Simulation::close();
        } catch (...) {
            restore_console(st);
            throw;
        }
        restore_console(st);
    });
}

int32_t destine_ls_is_loaded(int32_t* out) {
    return guarded([&](State& st) { *out = st.loaded ? 1 : 0; });
}

int32_t destine_ls_version(int32_t* api, destine_ls_str* version) {
    return guarded([&](State& st) {
        const std::pair<int, std::string> v = libsumo::Simulation::getVersion();
        *api = v.first;
        st.str = v.second;
        *version = destine_ls_str{st.str.data(), st.str.size()};
    });
}

int32_t destine_ls_step(destine_ls_step_view* out) {
    return guarded([&](State& st) {
        require_loaded(st);
        if (!st.started) {
            // As the TCP client: follow everyone present before the first step.
            for (const std::string& id : libsumo::Vehicle::getIDList()) {
                st.followed.insert(id);
            }
            for (const std::string& id : libsumo::Person::getIDList()) {
                st.followed_persons.insert(id);
            }
            st.started = true;
        }
        clear_step(st);
        libsumo::Simulation::step();
        using S = libsumo::Simulation;
        const double time_s = S::getTime();
        const int min_expected = S::getMinExpectedNumber();
        const std::vector<std::string> departed = S::getDepartedIDList();
        const std::vector<std::string> arrived = S::getArrivedIDList();
        const std::vector<std::string> teleporting = S::getStartingTeleportIDList();
        const std::vector<std::string> p_departed = S::getDepartedPersonIDList();
        const std::vector<std::string> p_arrived = S::getArrivedPersonIDList();
        st.departed.assign(departed);
        st.arrived.assign(arrived);
        st.teleporting.assign(teleporting);
        st.persons_departed.assign(p_departed);
        st.persons_arrived.assign(p_arrived);
        for (const std::string& id : arrived) {
            st.followed.erase(id);
        }
        for (const std::string& id : p_arrived) {
            st.followed_persons.erase(id);
        }
        read_followed(st, st.followed, departed, st.unreadable, read_vehicle);
        read_followed(st, st.followed_persons, p_departed, st.persons_unreadable, read_person);
        out->time_s = time_s;
        out->min_expected_vehicles = min_expected;
        out->vehicles = st.vehicles.view();
        out->departed = st.departed.view();
        out->arrived = st.arrived.view();
        out->teleporting = st.teleporting.view();
        out->unreadable = st.unreadable.view();
        out->persons = st.persons.view();
        out->persons_departed = st.persons_departed.view();
        out->persons_arrived = st.persons_arrived.view();
        out->persons_unreadable = st.persons_unreadable.view();
    });
}

int32_t destine_ls_get_double(int32_t domain, int32_t var, destine_ls_str id, double* out) {
    return guarded([&](State& st) {
        require_loaded(st);
        const std::string oid = to_string(id);
        switch (domain) {
            case DESTINE_LS_DOMAIN_SIM:
                switch (var) {
                    case libsumo::VAR_TIME: *out = libsumo::Simulation::getTime(); return;
                    case libsumo::VAR_DELTA_T: *out = libsumo::Simulation::getDeltaT(); return;
                    case libsumo::VAR_END: *out = libsumo::Simulation::getEndTime(); return;
                }
                break;
            case DESTINE_LS_DOMAIN_VEHICLE:
                switch (var) {
                    case libsumo::VAR_SPEED: *out = libsumo::Vehicle::getSpeed(oid); return;
                    case libsumo::VAR_ANGLE: *out = libsumo::Vehicle::getAngle(oid); return;
                    case libsumo::VAR_LENGTH: *out = libsumo::Vehicle::getLength(oid); return;
                    case libsumo::VAR_WIDTH: *out = libsumo::Vehicle::getWidth(oid); return;
                    case libsumo::VAR_ACCEL: *out = libsumo::Vehicle::getAccel(oid); return;
                }
                break;
            case DESTINE_LS_DOMAIN_LANE:
                switch (var) {
                    case libsumo::VAR_MAXSPEED: *out = libsumo::Lane::getMaxSpeed(oid); return;
                }
                break;
            case DESTINE_LS_DOMAIN_TLS:
                switch (var) {
                    case libsumo::TL_NEXT_SWITCH: *out = libsumo::TrafficLight::getNextSwitch(oid); return;
                }
                break;
        }
        unknown_var(domain, var, "double");
    });
}

int32_t destine_ls_get_int(int32_t domain, int32_t var, destine_ls_str id, int32_t* out) {
    return guarded([&](State& st) {
        require_loaded(st);
        const std::string oid = to_string(id);
        switch (domain) {
            case DESTINE_LS_DOMAIN_SIM:
                switch (var) {
                    case libsumo::VAR_MIN_EXPECTED_VEHICLES: *out = libsumo::Simulation::getMinExpectedNumber(); return;
                    case libsumo::VAR_LOADED_VEHICLES_NUMBER: *out = libsumo::Simulation::getLoadedNumber(); return;
                }
                break;
            case DESTINE_LS_DOMAIN_VEHICLE:
                switch (var) {
                    case libsumo::VAR_LANE_INDEX: *out = libsumo::Vehicle::getLaneIndex(oid); return;
                    case libsumo::VAR_SPEEDSETMODE: *out = libsumo::Vehicle::getSpeedMode(oid); return;
                    case libsumo::VAR_LANECHANGE_MODE: *out = libsumo::Vehicle::getLaneChangeMode(oid); return;
                }
                break;
            case DESTINE_LS_DOMAIN_EDGE:
                switch (var) {
                    case libsumo::VAR_LANE_INDEX: *out = libsumo::Edge::getLaneNumber(oid); return;
                }
                break;
        }
        unknown_var(domain, var, "int");
    });
}

int32_t destine_ls_get_string(int32_t domain, int32_t var, destine_ls_str id, destine_ls_str* out) {
    return guarded([&](State& st) {
        require_loaded(st);
        const std::string oid = to_string(id);
        bool known = true;
        switch (domain) {
            case DESTINE_LS_DOMAIN_VEHICLE:
                switch (var) {
                    case libsumo::VAR_ROAD_ID: st.str = libsumo::Vehicle::getRoadID(oid); break;
                    case libsumo::VAR_LANE_ID: st.str = libsumo::Vehicle::getLaneID(oid); break;
                    case libsumo::VAR_ROUTE_ID: st.str = libsumo::Vehicle::getRouteID(oid); break;
                    case libsumo::VAR_TYPE: st.str = libsumo::Vehicle::getTypeID(oid); break;
                    case libsumo::VAR_VEHICLECLASS: st.str = libsumo::Vehicle::getVehicleClass(oid); break;
                    default: known = false;
                }
                break;
            case DESTINE_LS_DOMAIN_EDGE:
                switch (var) {
                    case libsumo::FROM_JUNCTION: st.str = libsumo::Edge::getFromJunction(oid); break;
                    case libsumo::TO_JUNCTION: st.str = libsumo::Edge::getToJunction(oid); break;
                    default: known = false;
                }
                break;
            case DESTINE_LS_DOMAIN_TLS:
                switch (var) {
                    case libsumo::TL_RED_YELLOW_GREEN_STATE: st.str = libsumo::TrafficLight::getRedYellowGreenState(oid); break;
                    default: known = false;
                }
                break;
            case DESTINE_LS_DOMAIN_PERSON:
                switch (var) {
                    case libsumo::VAR_NEXT_EDGE: st.str = libsumo::Person::getNextEdge(oid); break;
                    default: known = false;
                }
                break;
            default:
                known = false;
        }
        if (!known) {
            unknown_var(domain, var, "string");
        }
        *out = destine_ls_str{st.str.data(), st.str.size()};
    });
}

int32_t destine_ls_get_strlist(int32_t domain, int32_t var, destine_ls_str id, destine_ls_strlist* out) {
    return guarded([&](State& st) {
        require_loaded(st);
        const std::string oid = to_string(id);
        std::vector<std::string> items;
        bool known = true;
        switch (domain) {
            case DESTINE_LS_DOMAIN_VEHICLE:
                switch (var) {
                    case libsumo::TRACI_ID_LIST: items = libsumo::Vehicle::getIDList(); break;
                    case libsumo::VAR_EDGES: items = libsumo::Vehicle::getRoute(oid); break;
                    default: known = false;
                }
                break;
            case DESTINE_LS_DOMAIN_EDGE:
                switch (var) {
                    case libsumo::TRACI_ID_LIST: items = libsumo::Edge::getIDList(); break;
                    default: known = false;
                }
                break;
            case DESTINE_LS_DOMAIN_LANE:
                switch (var) {
                    case libsumo::TRACI_ID_LIST: items = libsumo::Lane::getIDList(); break;
                    default: known = false;
                }
                break;
            case DESTINE_LS_DOMAIN_TLS:
                switch (var) {
                    case libsumo::TRACI_ID_LIST: items = libsumo::TrafficLight::getIDList(); break;
                    default: known = false;
                }
                break;
            case DESTINE_LS_DOMAIN_SIM:
                switch (var) {
                    case libsumo::VAR_DEPARTED_VEHICLES_IDS: items = libsumo::Simulation::getDepartedIDList(); break;
                    case libsumo::VAR_ARRIVED_VEHICLES_IDS: items = libsumo::Simulation::getArrivedIDList(); break;
                    case libsumo::VAR_TELEPORT_STARTING_VEHICLES_IDS: items = libsumo::Simulation::getStartingTeleportIDList(); break;
                    case libsumo::VAR_COLLIDING_VEHICLES_IDS: items = libsumo::Simulation::getCollidingVehiclesIDList(); break;
                    default: known = false;
                }
                break;
            default:
                known = false;
        }
        if (!known) {
            unknown_var(domain, var, "string list");
        }
        st.list.assign(items);
        *out = st.list.view();
    });
}

int32_t destine_ls_get_position(int32_t domain, int32_t var, destine_ls_str id, double* x, double* y) {
    return guarded([&](State& st) {
        require_loaded(st);
        if (domain != DESTINE_LS_DOMAIN_VEHICLE || var != libsumo::VAR_POSITION) {
            unknown_var(domain, var, "position");
        }
        const libsumo::TraCIPosition p = libsumo::Vehicle::getPosition(to_string(id));
        *x = p.x;
        *y = p.y;
    });
}

int32_t destine_ls_get_shape(int32_t domain, int32_t var, destine_ls_str id, const double** xy, size_t* n) {
    return guarded([&](State& st) {
        require_loaded(st);
        if (domain != DESTINE_LS_DOMAIN_LANE || var != libsumo::VAR_SHAPE) {
            unknown_var(domain, var, "shape");
        }
        const libsumo::TraCIPositionVector shape = libsumo::Lane::getShape(to_string(id));
        st.doubles.clear();
        for (const libsumo::TraCIPosition& p : shape.value) {
            st.doubles.push_back(p.x);
            st.doubles.push_back(p.y);
        }
        *xy = st.doubles.data();
        *n = shape.value.size();
    });
}

int32_t destine_ls_vehicle_next_tls(destine_ls_str id, destine_ls_next_tls_view* out) {
    return guarded([&](State& st) {
        require_loaded(st);
        const std::vector<libsumo::TraCINextTLSData> next = libsumo::Vehicle::getNextTLS(to_string(id));
        st.list.clear();
        st.ints.clear();
        st.doubles.clear();
        st.chars.clear();
        for (const libsumo::TraCINextTLSData& d : next) {
            st.list.push(d.id);
            st.ints.push_back(d.tlIndex);
            st.doubles.push_back(d.dist);
            st.chars.push_back(d.state);
        }
        out->tls_ids = st.list.view();
        out->link_index = st.ints.data();
        out->distance_m = st.doubles.data();
        out->state = st.chars.data();
        out->n = next.size();
    });
}

int32_t destine_ls_vehicle_set_speed(destine_ls_str id, double speed_mps) {
    return guarded([&](State& st) {
        require_loaded(st);
        libsumo::Vehicle::setSpeed(to_string(id), speed_mps);
    });
}

int32_t destine_ls_vehicle_slow_down(destine_ls_str id, double speed_mps, double duration_s) {
    return guarded([&](State& st) {
        require_loaded(st);
        libsumo::Vehicle::slowDown(to_string(id), speed_mps, duration_s);
    });
}

int32_t destine_ls_vehicle_set_speed_mode(destine_ls_str id, int32_t mode) {
    return guarded([&](State& st) {
        require_loaded(st);
        libsumo::Vehicle::setSpeedMode(to_string(id), mode);
    });
}

int32_t destine_ls_vehicle_change_lane(destine_ls_str id, int32_t lane_index, double duration_s) {
    return guarded([&](State& st) {
        require_loaded(st);
        libsumo::Vehicle::changeLane(to_string(id), lane_index, duration_s);
    });
}

int32_t destine_ls_vehicle_set_lane_change_mode(destine_ls_str id, int32_t mode) {
    return guarded([&](State& st) {
        require_loaded(st);
        libsumo::Vehicle::setLaneChangeMode(to_string(id), mode);
    });
}

int32_t destine_ls_vehicle_change_target(destine_ls_str id, destine_ls_str edge_id) {
    return guarded([&](State& st) {
        require_loaded(st);
        libsumo::Vehicle::changeTarget(to_string(id), to_string(edge_id));
    });
}

int32_t destine_ls_vehicle_set_route(destine_ls_str id, const destine_ls_str* edges, size_t n_edges) {
    return guarded([&](State& st) {
        require_loaded(st);
        std::vector<std::string> route;
        route.reserve(n_edges);
        for (size_t i = 0; i < n_edges; ++i) {
            route.push_back(to_string(edges[i]));
        }
        libsumo::Vehicle::setRoute(to_string(id), route);
    });
}

int32_t destine_ls_vehicle_set_accel(destine_ls_str id, double accel_mps2) {
    return guarded([&](State& st) {
        require_loaded(st);
        libsumo::Vehicle::setAccel(to_string(id), accel_mps2);
    });
}

int32_t destine_ls_vehicle_move_to_xy(destine_ls_str id, destine_ls_str edge_id, int32_t lane_index,
                                      double x_m, double y_m, double angle_deg, int32_t keep_route) {
    return guarded([&](State& st) {
        require_loaded(st);
        libsumo::Vehicle::moveToXY(to_string(id), to_string(edge_id), lane_index, x_m, y_m, angle_deg,
                                   keep_route);
    });
}

int32_t destine_ls_person_move_to_xy(destine_ls_str id, destine_ls_str edge_id, double x_m,
                                     double y_m, double angle_deg, int32_t keep_route) {
    return guarded([&](State& st) {
        require_loaded(st);
        libsumo::Person::moveToXY(to_string(id), to_string(edge_id), x_m, y_m, angle_deg, keep_route);
    });
}

int32_t destine_ls_person_set_type(destine_ls_str id, destine_ls_str type_id) {
    return guarded([&](State& st) {
        require_loaded(st);
        libsumo::Person::setType(to_string(id), to_string(type_id));
    });
}

int32_t destine_ls_vehicletype_copy(destine_ls_str type_id, destine_ls_str new_type_id) {
    return guarded([&](State& st) {
        require_loaded(st);
        libsumo::VehicleType::copy(to_string(type_id), to_string(new_type_id));
    });
}

int32_t destine_ls_vehicletype_set_parameter(destine_ls_str type_id, destine_ls_str key,
                                             destine_ls_str value) {
    return guarded([&](State& st) {
        require_loaded(st);
        libsumo::VehicleType::setParameter(to_string(type_id), to_string(key), to_string(value));
    });
}

}  // extern "C"
