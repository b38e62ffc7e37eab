//! The raw FFI to `cpp/libsumo_shim.h` and safe wrappers that copy every
//! answer out of the shim's buffers at once. The only `unsafe` code of the
//! crate lives here.
//!
//! Soundness rests on two rules of the shim (see its header): no C++
//! exception leaves a shim function, and the pointers it hands out stay valid
//! until the next shim call. The second is kept by [`Session`]: the one value
//! that may call the shim, unique per process and taken by `&mut`, so no two
//! calls overlap and each answer is copied before the next call.
#![allow(unsafe_code)]

use std::os::raw::c_char;
use std::sync::atomic::{AtomicBool, Ordering};

use crate::traci::{StepObservation, VehicleSample};

use super::ShimError;

const OK: i32 = 0;
const RECOVERABLE: i32 = 1;

#[repr(C)]
#[derive(Clone, Copy)]
struct LsStr {
    ptr: *const c_char,
    len: usize,
}

#[repr(C)]
#[derive(Clone, Copy)]
struct LsStrList {
    data: *const c_char,
    offsets: *const usize,
    count: usize,
}

#[repr(C)]
#[derive(Clone, Copy)]
struct LsColumns {
    n: usize,
    front_x_m: *const f64,
    front_y_m: *const f64,
    angle_deg: *const f64,
    speed_mps: *const f64,
    length_m: *const f64,
    width_m: *const f64,
    ids: LsStrList,
    lane_ids: LsStrList,
    road_ids: LsStrList,
    classes: LsStrList,
    type_ids: LsStrList,
}

#[repr(C)]
struct LsStepView {
    time_s: f64,
    min_expected_vehicles: i32,
    vehicles: LsColumns,
    departed: LsStrList,
    arrived: LsStrList,
    teleporting: LsStrList,
    unreadable: LsStrList,
    persons: LsColumns,
    persons_departed: LsStrList,
    persons_arrived: LsStrList,
    persons_unreadable: LsStrList,
}

#[repr(C)]
struct LsNextTlsView {
    tls_ids: LsStrList,
    link_index: *const i32,
    distance_m: *const f64,
    state: *const c_char,
    n: usize,
}

const EMPTY_LIST: LsStrList = LsStrList {
    data: std::ptr::null(),
    offsets: std::ptr::null(),
    count: 0,
};

const EMPTY_COLUMNS: LsColumns = LsColumns {
    n: 0,
    front_x_m: std::ptr::null(),
    front_y_m: std::ptr::null(),
    angle_deg: std::ptr::null(),
    speed_mps: std::ptr::null(),
    length_m: std::ptr::null(),
    width_m: std::ptr::null(),
    ids: EMPTY_LIST,
    lane_ids: EMPTY_LIST,
    road_ids: EMPTY_LIST,
    classes: EMPTY_LIST,
    type_ids: EMPTY_LIST,
};

impl LsStepView {
    fn empty() -> Self {
        LsStepView {
            time_s: 0.0,
            min_expected_vehicles: 0,
            vehicles: EMPTY_COLUMNS,
            departed: EMPTY_LIST,
            arrived: EMPTY_LIST,
            teleporting: EMPTY_LIST,
            unreadable: EMPTY_LIST,
            persons: EMPTY_COLUMNS,
            persons_departed: EMPTY_LIST,
            persons_arrived: EMPTY_LIST,
            persons_unreadable: EMPTY_LIST,
        }
    }
}

/// Declares the shim's functions (cpp/libsumo_shim.h). In a build without
/// the wheel (`destine_no_libsumo`) they are Rust functions that answer
/// "fatal: not built" instead, so nothing needs linking; the backend refuses
/// to launch before calling any of them.
macro_rules! shim {
    ($(fn $name:ident($($arg:ident: $ty:ty),* $(,)?) -> i32;)*) => {
        #[cfg(not(destine_no_libsumo))]
        extern "C" {
            fn destine_ls_last_error() -> LsStr;
            $(fn $name($($arg: $ty),*) -> i32;)*
        }

        #[cfg(destine_no_libsumo)]
        const NOT_BUILT: &str = "the libsumo backend is not built";

        #[cfg(destine_no_libsumo)]
        unsafe fn destine_ls_last_error() -> LsStr {
            ls(NOT_BUILT)
        }

        $(
            #[cfg(destine_no_libsumo)]
            #[allow(unused_variables)]
            unsafe fn $name($($arg: $ty),*) -> i32 {
                2
            }
        )*
    };
}

shim! {
    fn destine_ls_load(args: *const LsStr, n_args: usize, log_path: LsStr) -> i32;
    fn destine_ls_close() -> i32;
    fn destine_ls_version(api: *mut i32, version: *mut LsStr) -> i32;
    fn destine_ls_step(out: *mut LsStepView) -> i32;
    fn destine_ls_get_double(domain: i32, var: i32, id: LsStr, out: *mut f64) -> i32;
    fn destine_ls_get_int(domain: i32, var: i32, id: LsStr, out: *mut i32) -> i32;
    fn destine_ls_get_string(domain: i32, var: i32, id: LsStr, out: *mut LsStr) -> i32;
    fn destine_ls_get_strlist(domain: i32, var: i32, id: LsStr, out: *mut LsStrList) -> i32;
    fn destine_ls_get_position(domain: i32, var: i32, id: LsStr, x: *mut f64, y: *mut f64) -> i32;
    fn destine_ls_get_shape(domain: i32, var: i32, id: LsStr, xy: *mut *const f64, n: *mut usize) -> i32;
    fn destine_ls_vehicle_next_tls(id: LsStr, out: *mut LsNextTlsView) -> i32;
    fn destine_ls_vehicle_set_speed(id: LsStr, speed_mps: f64) -> i32;
    fn destine_ls_vehicle_slow_down(id: LsStr, speed_mps: f64, duration_s: f64) -> i32;
    fn destine_ls_vehicle_set_speed_mode(id: LsStr, mode: i32) -> i32;
    fn destine_ls_vehicle_change_lane(id: LsStr, lane_index: i32, duration_s: f64) -> i32;
    fn destine_ls_vehicle_set_lane_change_mode(id: LsStr, mode: i32) -> i32;
    fn destine_ls_vehicle_change_target(id: LsStr, edge_id: LsStr) -> i32;
    fn destine_ls_vehicle_set_route(id: LsStr, edges: *const LsStr, n_edges: usize) -> i32;
    fn destine_ls_vehicle_set_accel(id: LsStr, accel_mps2: f64) -> i32;
    fn destine_ls_vehicle_move_to_xy(
        id: LsStr,
        edge_id: LsStr,
        lane_index: i32,
        x_m: f64,
        y_m: f64,
        angle_deg: f64,
        keep_route: i32,
    ) -> i32;
    fn destine_ls_person_move_to_xy(
        id: LsStr,
        edge_id: LsStr,
        x_m: f64,
        y_m: f64,
        angle_deg: f64,
        keep_route: i32,
    ) -> i32;
    fn destine_ls_person_set_type(id: LsStr, type_id: LsStr) -> i32;
    fn destine_ls_vehicletype_copy(type_id: LsStr, new_type_id: LsStr) -> i32;
    fn destine_ls_vehicletype_set_parameter(type_id: LsStr, key: LsStr, value: LsStr) -> i32;
}

/// Borrow a Rust string for one call (the shim copies it before returning).
fn ls(s: &str) -> LsStr {
    LsStr {
        ptr: s.as_ptr().cast(),
        len: s.len(),
    }
}

fn fatal(message: impl Into<String>) -> ShimError {
    ShimError {
        recoverable: false,
        message: message.into(),
    }
}

/// The bytes of a shim string.
///
/// SAFETY (for callers): `s` must come from the shim's last answer (valid
/// until the next shim call), i.e. `len` readable bytes at `ptr`.
unsafe fn bytes<'a>(s: LsStr) -> &'a [u8] {
    if s.len == 0 || s.ptr.is_null() {
        return &[];
    }
    // SAFETY: the shim guarantees `len` readable bytes at `ptr` until its
    // next call; the caller copies them before then.
    unsafe { std::slice::from_raw_parts(s.ptr.cast::<u8>(), s.len) }
}

/// An owned copy of a shim string; not UTF-8 is fatal (as a malformed TCP
/// frame is).
///
/// SAFETY (for callers): as [`bytes`].
unsafe fn string(s: LsStr, what: &str) -> Result<String, ShimError> {
    // SAFETY: forwarded to the caller's guarantee.
    let b = unsafe { bytes(s) };
    String::from_utf8(b.to_vec())
        .map_err(|_| fatal(format!("libsumo gave a {what} that is not UTF-8")))
}

/// `n` values at `p`, copied.
///
/// SAFETY (for callers): `p` must point to `n` values of the shim's last
/// answer (or `n == 0`).
unsafe fn array<T: Copy>(p: *const T, n: usize, what: &str) -> Result<Vec<T>, ShimError> {
    if n == 0 {
        return Ok(Vec::new());
    }
    if p.is_null() {
        return Err(fatal(format!("libsumo gave no {what} for {n} values")));
    }
    // SAFETY: the shim guarantees `n` values at `p` until its next call.
    Ok(unsafe { std::slice::from_raw_parts(p, n) }.to_vec())
}

/// An owned copy of a shim string list; offsets that are not increasing are
/// fatal, never a panic.
///
/// SAFETY (for callers): `l` must come from the shim's last answer:
/// `count + 1` offsets, and `offsets[count]` bytes of data.
unsafe fn string_list(l: LsStrList, what: &str) -> Result<Vec<String>, ShimError> {
    if l.count == 0 {
        return Ok(Vec::new());
    }
    if l.offsets.is_null() {
        return Err(fatal(format!("libsumo gave a {what} list without offsets")));
    }
    let n_offsets = l
        .count
        .checked_add(1)
        .ok_or_else(|| fatal(format!("libsumo gave a {what} list of impossible length")))?;
    // SAFETY: the shim guarantees `count + 1` offsets until its next call.
    let offsets = unsafe { std::slice::from_raw_parts(l.offsets, n_offsets) };
    let total = offsets.last().copied().unwrap_or(0);
    let data: &[u8] = if total == 0 || l.data.is_null() {
        &[]
    } else {
        // SAFETY: the shim guarantees `offsets[count]` bytes of data.
        unsafe { std::slice::from_raw_parts(l.data.cast::<u8>(), total) }
    };
    let mut out = Vec::with_capacity(l.count);
    for w in offsets.windows(2) {
        let chunk = data
            .get(w[0]..w[1])
            .ok_or_else(|| fatal(format!("libsumo gave a {what} list with bad offsets")))?;
        let s = std::str::from_utf8(chunk)
            .map_err(|_| fatal(format!("libsumo gave a {what} that is not UTF-8")))?;
        out.push(s.to_owned());
    }
    Ok(out)
}

/// The failure of the last shim call, from its status.
fn check(status: i32) -> Result<(), ShimError> {
    if status == OK {
        return Ok(());
    }
    // SAFETY: `destine_ls_last_error` only reads the shim's message buffer,
    // valid until the next shim call; we copy it at once.
    let msg = unsafe { bytes(destine_ls_last_error()) };
    let message = String::from_utf8_lossy(msg).into_owned();
    Err(ShimError {
        recoverable: status == RECOVERABLE,
        message,
    })
}

/// Set while a [`Session`] exists.
static OPEN: AtomicBool = AtomicBool::new(false);

/// The right to call the shim: at most one per process. Every call takes
/// `&mut self`, so calls never overlap and each answer is copied before the
/// next call.
#[derive(Debug)]
pub(super) struct Session {
    _private: (),
}

impl Session {
    /// The session, or `None` when another one exists in this process.
    pub(super) fn acquire() -> Option<Session> {
        OPEN.compare_exchange(false, true, Ordering::AcqRel, Ordering::Acquire)
            .ok()
            .map(|_| Session { _private: () })
    }

    /// Load a simulation with sumo's command line `args` (no program name);
    /// SUMO's console output goes to `log_path`.
    pub(super) fn load(&mut self, args: &[String], log_path: &str) -> Result<(), ShimError> {
        let argv: Vec<LsStr> = args.iter().map(|a| ls(a)).collect();
        // SAFETY: `argv` and the strings it points into outlive the call,
        // which copies them; the shim catches every C++ exception.
        check(unsafe { destine_ls_load(argv.as_ptr(), argv.len(), ls(log_path)) })
    }

    /// Close the simulation (a no-op when none is loaded).
    pub(super) fn close(&mut self) -> Result<(), ShimError> {
        // SAFETY: no arguments; the shim catches every C++ exception.
        check(unsafe { destine_ls_close() })
    }

    /// `(TraCI API version, SUMO version string)`.
    pub(super) fn version(&mut self) -> Result<(i32, String), ShimError> {
        let mut api = 0i32;
        let mut v = LsStr {
            ptr: std::ptr::null(),
            len: 0,
        };
        // SAFETY: both out-pointers are valid locals.
        check(unsafe { destine_ls_version(&mut api, &mut v) })?;
        // SAFETY: `v` is the shim's answer to the call just made.
        Ok((api, unsafe { string(v, "version") }?))
    }

    /// Advance one step; every followed vehicle's state, unsorted.
    pub(super) fn step(&mut self) -> Result<StepObservation, ShimError> {
        let mut v = LsStepView::empty();
        // SAFETY: `v` is a valid out-pointer; the shim fills it with
        // pointers into its own buffers.
        check(unsafe { destine_ls_step(&mut v) })?;
        // SAFETY: every pointer of `v` is the answer to the call just made,
        // with `n` values per column; nothing calls the shim until the
        // copies below are done (`&mut self`).
        unsafe { copy_step(&v) }
    }

    pub(super) fn get_double(&mut self, domain: u8, var: u8, id: &str) -> Result<f64, ShimError> {
        let mut out = f64::NAN;
        // SAFETY: `id` outlives the call; `out` is a valid local.
        check(unsafe { destine_ls_get_double(domain.into(), var.into(), ls(id), &mut out) })?;
        Ok(out)
    }

    pub(super) fn get_int(&mut self, domain: u8, var: u8, id: &str) -> Result<i32, ShimError> {
        let mut out = 0i32;
        // SAFETY: `id` outlives the call; `out` is a valid local.
        check(unsafe { destine_ls_get_int(domain.into(), var.into(), ls(id), &mut out) })?;
        Ok(out)
    }

    pub(super) fn get_string(
        &mut self,
        domain: u8,
        var: u8,
        id: &str,
    ) -> Result<String, ShimError> {
        let mut out = LsStr {
            ptr: std::ptr::null(),
            len: 0,
        };
        // SAFETY: `id` outlives the call; `out` is a valid local.
        check(unsafe { destine_ls_get_string(domain.into(), var.into(), ls(id), &mut out) })?;
        // SAFETY: `out` is the answer to the call just made.
        unsafe { string(out, "string") }
    }

    pub(super) fn get_string_list(
        &mut self,
        domain: u8,
        var: u8,
        id: &str,
    ) -> Result<Vec<String>, ShimError> {
        let mut out = EMPTY_LIST;
        // SAFETY: `id` outlives the call; `out` is a valid local.
        check(unsafe { destine_ls_get_strlist(domain.into(), var.into(), ls(id), &mut out) })?;
        // SAFETY: `out` is the answer to the call just made.
        unsafe { string_list(out, "string") }
    }

    pub(super) fn get_position(
        &mut self,
        domain: u8,
        var: u8,
        id: &str,
    ) -> Result<(f64, f64), ShimError> {
        let (mut x, mut y) = (f64::NAN, f64::NAN);
        // SAFETY: `id` outlives the call; `x`, `y` are valid locals.
        check(unsafe {
            destine_ls_get_position(domain.into(), var.into(), ls(id), &mut x, &mut y)
        })?;
        Ok((x, y))
    }

    /// A polygon as `(x, y)` points.
    pub(super) fn get_shape(
        &mut self,
        domain: u8,
        var: u8,
        id: &str,
    ) -> Result<Vec<(f64, f64)>, ShimError> {
        let mut xy: *const f64 = std::ptr::null();
        let mut n = 0usize;
        // SAFETY: `id` outlives the call; `xy`, `n` are valid locals.
        check(unsafe { destine_ls_get_shape(domain.into(), var.into(), ls(id), &mut xy, &mut n) })?;
        let len = n
            .checked_mul(2)
            .ok_or_else(|| fatal("libsumo gave a shape of impossible length"))?;
        // SAFETY: the shim answered `2 n` doubles at `xy`.
        let flat = unsafe { array(xy, len, "shape") }?;
        Ok(flat.chunks_exact(2).map(|c| (c[0], c[1])).collect())
    }

    /// `(tls id, link index, distance m, state char)` per light ahead.
    pub(super) fn vehicle_next_tls(
        &mut self,
        id: &str,
    ) -> Result<Vec<(String, i32, f64, u8)>, ShimError> {
        let mut v = LsNextTlsView {
            tls_ids: EMPTY_LIST,
            link_index: std::ptr::null(),
            distance_m: std::ptr::null(),
            state: std::ptr::null(),
            n: 0,
        };
        // SAFETY: `id` outlives the call; `v` is a valid local.
        check(unsafe { destine_ls_vehicle_next_tls(ls(id), &mut v) })?;
        // SAFETY: every pointer of `v` is the answer to the call just made,
        // `n` values each.
        let (ids, index, dist, state) = unsafe {
            (
                string_list(v.tls_ids, "traffic light id")?,
                array(v.link_index, v.n, "link indices")?,
                array(v.distance_m, v.n, "distances")?,
                array(v.state.cast::<u8>(), v.n, "states")?,
            )
        };
        if ids.len() != v.n {
            return Err(fatal("libsumo gave mismatched next-TLS columns"));
        }
        Ok(ids
            .into_iter()
            .zip(index)
            .zip(dist)
            .zip(state)
            .map(|(((i, l), d), s)| (i, l, d, s))
            .collect())
    }

    pub(super) fn set_speed(&mut self, id: &str, speed_mps: f64) -> Result<(), ShimError> {
        // SAFETY: `id` outlives the call, which copies it.
        check(unsafe { destine_ls_vehicle_set_speed(ls(id), speed_mps) })
    }

    pub(super) fn slow_down(
        &mut self,
        id: &str,
        speed_mps: f64,
        duration_s: f64,
    ) -> Result<(), ShimError> {
        // SAFETY: `id` outlives the call, which copies it.
        check(unsafe { destine_ls_vehicle_slow_down(ls(id), speed_mps, duration_s) })
    }

    pub(super) fn set_speed_mode(&mut self, id: &str, mode: i32) -> Result<(), ShimError> {
        // SAFETY: `id` outlives the call, which copies it.
        check(unsafe { destine_ls_vehicle_set_speed_mode(ls(id), mode) })
    }

    pub(super) fn change_lane(
        &mut self,
        id: &str,
        lane_index: i32,
        duration_s: f64,
    ) -> Result<(), ShimError> {
        // SAFETY: `id` outlives the call, which copies it.
        check(unsafe { destine_ls_vehicle_change_lane(ls(id), lane_index, duration_s) })
    }

    pub(super) fn set_lane_change_mode(&mut self, id: &str, mode: i32) -> Result<(), ShimError> {
        // SAFETY: `id` outlives the call, which copies it.
        check(unsafe { destine_ls_vehicle_set_lane_change_mode(ls(id), mode) })
    }

    pub(super) fn change_target(&mut self, id: &str, edge_id: &str) -> Result<(), ShimError> {
        // SAFETY: both strings outlive the call, which copies them.
        check(unsafe { destine_ls_vehicle_change_target(ls(id), ls(edge_id)) })
    }

    pub(super) fn set_route(&mut self, id: &str, edges: &[String]) -> Result<(), ShimError> {
        let e: Vec<LsStr> = edges.iter().map(|s| ls(s)).collect();
        // SAFETY: `id`, `e` and the strings it points into outlive the call,
        // which copies them.
        check(unsafe { destine_ls_vehicle_set_route(ls(id), e.as_ptr(), e.len()) })
    }

    pub(super) fn set_accel(&mut self, id: &str, accel_mps2: f64) -> Result<(), ShimError> {
        // SAFETY: `id` outlives the call, which copies it.
        check(unsafe { destine_ls_vehicle_set_accel(ls(id), accel_mps2) })
    }

    #[allow(clippy::too_many_arguments)]
    pub(super) fn move_to_xy(
        &mut self,
        id: &str,
        edge_id: &str,
        lane_index: i32,
        x_m: f64,
        y_m: f64,
        angle_deg: f64,
        keep_route: i32,
    ) -> Result<(), ShimError> {
        // SAFETY: both strings outlive the call, which copies them.
        check(unsafe {
            destine_ls_vehicle_move_to_xy(
                ls(id),
                ls(edge_id),
                lane_index,
                x_m,
                y_m,
                angle_deg,
                keep_route,
            )
        })
    }

    pub(super) fn person_move_to_xy(
        &mut self,
        id: &str,
        edge_id: &str,
        xy_m: [f64; 2],
        angle_deg: f64,
        keep_route: i32,
    ) -> Result<(), ShimError> {
        // SAFETY: both strings outlive the call, which copies them.
        check(unsafe {
            destine_ls_person_move_to_xy(
                ls(id),
                ls(edge_id),
                xy_m[0],
                xy_m[1],
                angle_deg,
                keep_route,
            )
        })
    }

    pub(super) fn person_set_type(&mut self, id: &str, type_id: &str) -> Result<(), ShimError> {
        // SAFETY: both strings outlive the call, which copies them.
        check(unsafe { destine_ls_person_set_type(ls(id), ls(type_id)) })
    }

    pub(super) fn vehicletype_copy(
        &mut self,
        type_id: &str,
        new_id: &str,
    ) -> Result<(), ShimError> {
        // SAFETY: both strings outlive the call, which copies them.
        check(unsafe { destine_ls_vehicletype_copy(ls(type_id), ls(new_id)) })
    }

    pub(super) fn vehicletype_set_parameter(
        &mut self,
        type_id: &str,
        key: &str,
        value: &str,
    ) -> Result<(), ShimError> {
        // SAFETY: the strings outlive the call, which copies them.
        check(unsafe { destine_ls_vehicletype_set_parameter(ls(type_id), ls(key), ls(value)) })
    }
}

impl Drop for Session {
    fn drop(&mut self) {
        OPEN.store(false, Ordering::Release);
    }
}

/// Copy a step view into an observation (vehicles and persons in the
/// shim's order).
///
/// SAFETY (for callers): `v` must be the shim's answer to the last call.
unsafe fn copy_step(v: &LsStepView) -> Result<StepObservation, ShimError> {
    // SAFETY: forwarded: every column has `n` values, every list its offsets.
    let (vehicles, persons) = unsafe {
        (
            copy_columns(&v.vehicles, "vehicle")?,
            copy_columns(&v.persons, "person")?,
        )
    };
    // SAFETY: as above.
    let lists = unsafe {
        [
            string_list(v.departed, "departed id")?,
            string_list(v.arrived, "arrived id")?,
            string_list(v.teleporting, "teleporting id")?,
            string_list(v.unreadable, "unreadable vehicle")?,
            string_list(v.persons_departed, "departed person id")?,
            string_list(v.persons_arrived, "arrived person id")?,
            string_list(v.persons_unreadable, "unreadable person")?,
        ]
    };
    let [departed, arrived, teleporting, unreadable, persons_departed, persons_arrived, persons_unreadable] =
        lists;
    Ok(StepObservation {
        time_s: v.time_s,
        departed,
        arrived,
        teleporting,
        min_expected_vehicles: v.min_expected_vehicles,
        vehicles,
        unreadable: pairs(unreadable)?,
        persons_departed,
        persons_arrived,
        persons,
        persons_unreadable: pairs(persons_unreadable)?,
    })
}

/// `(id, reason)` pairs from a flat list of 2 strings per pair.
fn pairs(flat: Vec<String>) -> Result<Vec<(String, String)>, ShimError> {
    if !flat.len().is_multiple_of(2) {
        return Err(fatal("libsumo gave an unpaired unreadable list"));
    }
    let mut it = flat.into_iter();
    let mut out = Vec::new();
    while let (Some(id), Some(reason)) = (it.next(), it.next()) {
        out.push((id, reason));
    }
    Ok(out)
}

/// Copy one set of state columns into samples.
///
/// SAFETY (for callers): `c` must be part of the shim's answer to the last call.
unsafe fn copy_columns(c: &LsColumns, what: &str) -> Result<Vec<VehicleSample>, ShimError> {
    let n = c.n;
    // SAFETY: forwarded: every column has `n` values, every list its offsets.
    let (x, y, angle, speed, length, width, ids, lanes, roads, classes, types) = unsafe {
        (
            array(c.front_x_m, n, "x")?,
            array(c.front_y_m, n, "y")?,
            array(c.angle_deg, n, "angles")?,
            array(c.speed_mps, n, "speeds")?,
            array(c.length_m, n, "lengths")?,
            array(c.width_m, n, "widths")?,
            string_list(c.ids, "id")?,
            string_list(c.lane_ids, "lane id")?,
            string_list(c.road_ids, "road id")?,
            string_list(c.classes, "vehicle class")?,
            string_list(c.type_ids, "type id")?,
        )
    };
    if [
        ids.len(),
        lanes.len(),
        roads.len(),
        classes.len(),
        types.len(),
    ]
    .iter()
    .any(|&l| l != n)
    {
        return Err(fatal(format!(
            "libsumo gave {what} columns of different lengths"
        )));
    }
    let mut out = Vec::with_capacity(n);
    let columns = ids
        .into_iter()
        .zip(lanes)
        .zip(roads)
        .zip(classes)
        .zip(types);
    for (i, ((((id, lane_id), road_id), vehicle_class), type_id)) in columns.enumerate() {
        out.push(VehicleSample {
            id,
            front_x_m: x[i],
            front_y_m: y[i],
            angle_deg: angle[i],
            speed_mps: speed[i],
            length_m: length[i],
            width_m: width[i],
            lane_id,
            road_id,
            vehicle_class,
            type_id,
        });
    }
    Ok(out)
}
