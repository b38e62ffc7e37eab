/*
 * destine's C shim over SUMO's in-process C++ API (libsumo, eclipse-sumo
 * 1.28.0). Built by sim/build.rs with the `cc` crate and called from
 * sim/src/libsumo/ffi.rs.
 *
 * Conventions
 * - Every function returns a status: DESTINE_LS_OK, DESTINE_LS_RECOVERABLE
 *   (libsumo::TraCIException: SUMO refused the command, the simulation is
 *   still usable) or DESTINE_LS_FATAL (any other exception, or the shim's own
 *   usage errors such as "no simulation loaded"). No C++ exception ever
 *   leaves a function of this file.
 * - After a failure, destine_ls_last_error() gives the message.
 * - Strings going in are (pointer, length) pairs of UTF-8 bytes, not
 *   NUL-terminated; the pointer may be NULL when the length is 0.
 * - Strings and arrays coming out point into buffers the shim owns. They stay
 *   valid until the next call of any destine_ls_* function, and must be
 *   copied before it. The shim holds one simulation per process (libsumo is
 *   a singleton) and is not thread-safe: the caller serializes every call.
 * - Units are SUMO's: metres, seconds, m/s, m/s^2, degrees clockwise from
 *   north; positions are the front bumper in the network frame.
 */
#ifndef DESTINE_LIBSUMO_SHIM_H
#define DESTINE_LIBSUMO_SHIM_H

#include <stddef.h>
#include <stdint.h>

#ifdef __cplusplus
extern "C" {
#endif

#define DESTINE_LS_OK 0
#define DESTINE_LS_RECOVERABLE 1
#define DESTINE_LS_FATAL 2

/* The TraCI domains of the generic getters (TraCI's get command ids). */
#define DESTINE_LS_DOMAIN_TLS 0xa2
#define DESTINE_LS_DOMAIN_LANE 0xa3
#define DESTINE_LS_DOMAIN_VEHICLE 0xa4
#define DESTINE_LS_DOMAIN_EDGE 0xaa
#define DESTINE_LS_DOMAIN_PERSON 0xae
#define DESTINE_LS_DOMAIN_SIM 0xab

/* A string: `len` bytes at `ptr` (no terminating NUL required). */
typedef struct {
    const char* ptr;
    size_t len;
} destine_ls_str;

/* A list of `count` strings packed into `data`: string i is the bytes
 * data[offsets[i] .. offsets[i + 1]]. `offsets` has count + 1 entries. */
typedef struct {
    const char* data;
    const size_t* offsets;
    size_t count;
} destine_ls_strlist;

/* The states of `n` vehicles (or walking persons): column i of every array
 * is object i. */
typedef struct {
    size_t n;
    const double* front_x_m;  /* n: front bumper x, metres */
    const double* front_y_m;  /* n: front bumper y, metres */
    const double* angle_deg;  /* n: degrees clockwise from north */
    const double* speed_mps;  /* n */
    const double* length_m;   /* n */
    const double* width_m;    /* n */
    destine_ls_strlist ids;       /* n */
    destine_ls_strlist lane_ids;  /* n */
    destine_ls_strlist road_ids;  /* n */
    destine_ls_strlist classes;   /* n: SUMO vehicle class */
    destine_ls_strlist type_ids;  /* n */
} destine_ls_columns;

/* Everything one step observed. The vehicles and persons are the ones the
 * TCP client follows with subscriptions (see destine_ls_step). */
typedef struct {
    /* Simulation time after the step, seconds. */
    double time_s;
    /* Vehicles and persons in the network plus those waiting to depart. */
    int32_t min_expected_vehicles;
    destine_ls_columns vehicles;
    destine_ls_strlist departed;     /* departed in this step */
    destine_ls_strlist arrived;      /* arrived in this step */
    destine_ls_strlist teleporting;  /* started a teleport in this step */
    /* Pairs (vehicle id, SUMO's reason): 2 strings per unreadable vehicle. */
    destine_ls_strlist unreadable;
    /* Walking persons (persons riding a vehicle are left out). */
    destine_ls_columns persons;
    destine_ls_strlist persons_departed;
    destine_ls_strlist persons_arrived;
    /* Pairs (person id, SUMO's reason). */
    destine_ls_strlist persons_unreadable;
} destine_ls_step_view;

/* One traffic light ahead of a vehicle (libsumo::TraCINextTLSData). */
typedef struct {
    destine_ls_strlist tls_ids;   /* n */
    const int32_t* link_index;    /* n */
    const double* distance_m;     /* n */
    const char* state;            /* n characters, one per light */
    size_t n;
} destine_ls_next_tls_view;

/* The message of the last failed call (empty after a success). */
destine_ls_str destine_ls_last_error(void);

/* Load a simulation: `args` are sumo's command line without the program
 * name (e.g. "-c", "x.sumocfg", "--seed", "42"). While the simulation runs,
 * everything SUMO writes to std::cout / std::cerr goes to `log_path`
 * (truncated) instead of the terminal; on a failed load the message says
 * what SUMO wrote ("Error: File ... is not accessible"). */
int32_t destine_ls_load(const destine_ls_str* args, size_t n_args, destine_ls_str log_path);

/* Close the simulation (a no-op when none is loaded). */
int32_t destine_ls_close(void);

/* 1 when a simulation is loaded, else 0. */
int32_t destine_ls_is_loaded(int32_t* out);

/* TraCI API version and SUMO's version string. */
int32_t destine_ls_version(int32_t* api, destine_ls_str* version);

/* Advance one step and observe every vehicle and walking person, in one
 * call. They are those the TCP client's subscriptions return: every one
 * present before the first step, plus each one that departed since, minus
 * the arrived. */
int32_t destine_ls_step(destine_ls_step_view* out);

/* Generic getters of `var` (TraCI variable ids) on `id` in `domain`
 * (DESTINE_LS_DOMAIN_*). A (domain, var) the shim does not know is fatal.
 *   double:  sim time 0x66, delta t 0x7b; vehicle speed 0x40, angle 0x43,
 *            length 0x44, width 0x4d, accel 0x46; lane max speed 0x41;
 *            tls next switch 0x2d
 *   int:     sim min expected 0x7d, loaded number 0x71; vehicle lane index
 *            0x52, speed mode 0xb3, lane change mode 0xb6; edge lane count
 *            0x52
 *   string:  vehicle road 0x50, lane 0x51, route id 0x53, type 0x4f,
 *            class 0x49; edge from junction 0x7b, to junction 0x7c; tls
 *            state 0x20; person next edge 0xc1
 *   strlist: id list 0x00 of vehicle/edge/lane/tls; vehicle route 0x54;
 *            sim departed 0x74, arrived 0x7a, teleport starting 0x76
 *   position: vehicle position 0x42 (x, y)
 *   shape:   lane shape 0x4e, n points as xy pairs in 2n doubles */
int32_t destine_ls_get_double(int32_t domain, int32_t var, destine_ls_str id, double* out);
int32_t destine_ls_get_int(int32_t domain, int32_t var, destine_ls_str id, int32_t* out);
int32_t destine_ls_get_string(int32_t domain, int32_t var, destine_ls_str id, destine_ls_str* out);
int32_t destine_ls_get_strlist(int32_t domain, int32_t var, destine_ls_str id, destine_ls_strlist* out);
int32_t destine_ls_get_position(int32_t domain, int32_t var, destine_ls_str id, double* x, double* y);
int32_t destine_ls_get_shape(int32_t domain, int32_t var, destine_ls_str id, const double** xy, size_t* n);

/* The traffic lights ahead of vehicle `id`, nearest first. */
int32_t destine_ls_vehicle_next_tls(destine_ls_str id, destine_ls_next_tls_view* out);

/* Vehicle set-commands (libsumo::Vehicle::*, SUMO's semantics). */
int32_t destine_ls_vehicle_set_speed(destine_ls_str id, double speed_mps);
int32_t destine_ls_vehicle_slow_down(destine_ls_str id, double speed_mps, double duration_s);
int32_t destine_ls_vehicle_set_speed_mode(destine_ls_str id, int32_t mode);
int32_t destine_ls_vehicle_change_lane(destine_ls_str id, int32_t lane_index, double duration_s);
int32_t destine_ls_vehicle_set_lane_change_mode(destine_ls_str id, int32_t mode);
int32_t destine_ls_vehicle_change_target(destine_ls_str id, destine_ls_str edge_id);
int32_t destine_ls_vehicle_set_route(destine_ls_str id, const destine_ls_str* edges, size_t n_edges);
int32_t destine_ls_vehicle_set_accel(destine_ls_str id, double accel_mps2);
int32_t destine_ls_vehicle_move_to_xy(destine_ls_str id, destine_ls_str edge_id, int32_t lane_index,
                                      double x_m, double y_m, double angle_deg, int32_t keep_route);

/* Person and vehicle-type commands (libsumo::Person::*, VehicleType::*). */
int32_t destine_ls_person_move_to_xy(destine_ls_str id, destine_ls_str edge_id, double x_m,
                                     double y_m, double angle_deg, int32_t keep_route);
int32_t destine_ls_person_set_type(destine_ls_str id, destine_ls_str type_id);
int32_t destine_ls_vehicletype_copy(destine_ls_str type_id, destine_ls_str new_type_id);
int32_t destine_ls_vehicletype_set_parameter(destine_ls_str type_id, destine_ls_str key,
                                             destine_ls_str value);

#ifdef __cplusplus
}
#endif

#endif
