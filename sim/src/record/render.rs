//! PNG renderings (tiny-skia) of the worst predictions of an
//! [`InspectReport`]: their geometry read back from the recording (the
//! agent's boxes, the prediction's modes and goals), drawn over the map near
//! the agent.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use destine_predictor::{T_OBS, T_PRED};
use rerun::EntityPath;

use super::buffer::{AGENTS_ENTITY, GOALS_ENTITY, MODES_ENTITY, PEOPLE_ENTITY};
use super::inspect::{InspectReport, WorstCase};
use super::read::{
    component, f32s, for_each_chunk, io_err, labels_of_row, points2, row_batch, row_times, strips2,
    u32s, RecordingContents, RrdReadError,
};
use super::write::box_centre;

/// What the recording shows of one prediction: the agent's box at the step
/// the prediction was made, its history (box centres over the observation
/// window up to that step) and realized path (box centres after it, to the
/// step it matured), the prediction's modes and goals. Empty where the
/// recording has nothing.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct CaseGeometry {
    /// The agent's box (closed strip) at the made step.
    pub footprint: Vec<[f32; 2]>,
    /// `[<= T_OBS]` box centres at the steps `made - T_OBS + 1 ..= made`.
    pub history: Vec<[f32; 2]>,
    /// `[K][T]` the modes as logged.
    pub modes: Vec<Vec<[f32; 2]>>,
    /// `[K]` each mode's logged opacity (probability), 0..=255.
    pub mode_alpha: Vec<u8>,
    pub goals: Vec<[f32; 2]>,
    /// `[<= T_PRED]` box centres at the steps `made + 1 ..= matured`.
    pub realized: Vec<[f32; 2]>,
}

/// The step window of one case: `[first, made, last]`.
#[derive(Debug, Clone, Copy)]
struct Window {
    first: i64,
    made: i64,
    last: i64,
}

/// Reads the geometry of `cases` from the recording (a second pass over the
/// file); one [`CaseGeometry`] per case, in order.
pub fn read_case_geometry(
    path: &Path,
    cases: &[WorstCase],
) -> Result<Vec<CaseGeometry>, RrdReadError> {
    let windows: Vec<Window> = cases
        .iter()
        .map(|c| {
            let made = i64::try_from(c.made_step).unwrap_or(i64::MAX);
            let t_obs = i64::try_from(T_OBS).unwrap_or(0);
            let t_pred = i64::try_from(T_PRED).unwrap_or(0);
            Window {
                first: made.saturating_sub(t_obs - 1),
                made,
                last: c.matured_step.unwrap_or(made.saturating_add(t_pred)),
            }
        })
        .collect();
    let mut out = vec![CaseGeometry::default(); cases.len()];
    // Box centres by case and step (a step is in one chunk row only).
    let mut centres: Vec<BTreeMap<i64, [f32; 2]>> = vec![BTreeMap::new(); cases.len()];
    let agents = EntityPath::from(AGENTS_ENTITY);
    let modes = EntityPath::from(MODES_ENTITY);
    let goals = EntityPath::from(GOALS_ENTITY);
    let people = EntityPath::from(PEOPLE_ENTITY);
    for_each_chunk(path, |chunk| {
        let entity = chunk.entity_path();
        let is_agents = *entity == agents;
        let is_modes = *entity == modes;
        if *entity == people {
            person_geometry(chunk, cases, &windows, &mut out, &mut centres);
            return;
        }
        if !(is_agents || is_modes || *entity == goals) {
            return;
        }
        let times = row_times(chunk);
        let labels = if is_agents || is_modes {
            component(chunk, "LineStrips2D:labels")
        } else {
            component(chunk, "Points2D:labels")
        };
        let strips_col = component(chunk, "LineStrips2D:strips");
        let colors_col = component(chunk, "LineStrips2D:colors");
        let points_col = component(chunk, "Points2D:positions");
        for (row, t) in times.iter().enumerate() {
            let Some(step) = t.step else { continue };
            let wanted: Vec<usize> = (0..cases.len())
                .filter(|&i| {
                    let w = windows[i];
                    if is_agents {
                        (w.first..=w.last).contains(&step)
                    } else {
                        step == w.made
                    }
                })
                .collect();
            if wanted.is_empty() {
                continue;
            }
            let ids = labels_of_row(labels, row);
            if is_agents || is_modes {
                let strips = strips_col
                    .and_then(|c| row_batch(c, row))
                    .map(|b| strips2(&b))
                    .unwrap_or_default();
                let colors = colors_col
                    .and_then(|c| row_batch(c, row))
                    .map(|b| u32s(&b))
                    .unwrap_or_default();
                for i in wanted {
                    let mine = ids
                        .iter()
                        .zip(&strips)
                        .enumerate()
                        .filter(|(_, (id, _))| **id == cases[i].agent);
                    let g = &mut out[i];
                    for (j, (_, strip)) in mine {
                        if is_agents {
                            if let Some(c) = box_centre(strip) {
                                centres[i].insert(step, c);
                            }
                            if step == windows[i].made {
                                g.footprint = strip.clone();
                            }
                        } else {
                            let color = colors.get(j).or(colors.last());
                            g.mode_alpha.push(color.map_or(255, |c| (c & 0xff) as u8));
                            g.modes.push(strip.clone());
                        }
                    }
                }
            } else {
                let pts = points_col
                    .and_then(|c| row_batch(c, row))
                    .map(|b| points2(&b))
                    .unwrap_or_default();
                for i in wanted {
                    out[i].goals = ids
                        .iter()
                        .zip(&pts)
                        .filter(|(id, _)| **id == cases[i].agent)
                        .map(|(_, p)| *p)
                        .collect();
                }
            }
        }
    })?;
    for ((g, w), c) in out.iter_mut().zip(&windows).zip(centres) {
        g.history = c.range(w.first..=w.made).map(|(_, p)| *p).collect();
        g.realized = c.range(w.made + 1..=w.last).map(|(_, p)| *p).collect();
    }
    Ok(out)
}

/// The people's part of [`read_case_geometry`]: a person's disc centres are
/// its history and realized path, its disc (a 12-gon) at the made step its
/// footprint.
fn person_geometry(
    chunk: &rerun::log::Chunk,
    cases: &[WorstCase],
    windows: &[Window],
    out: &mut [CaseGeometry],
    centres: &mut [BTreeMap<i64, [f32; 2]>],
) {
    let labels = component(chunk, "Points2D:labels");
    let positions = component(chunk, "Points2D:positions");
    let radii = component(chunk, "Points2D:radii");
    for (row, t) in row_times(chunk).iter().enumerate() {
        let Some(step) = t.step else { continue };
        let ids = labels_of_row(labels, row);
        let pts = positions
            .and_then(|c| row_batch(c, row))
            .map(|b| points2(&b))
            .unwrap_or_default();
        let rs = radii
            .and_then(|c| row_batch(c, row))
            .map(|b| f32s(&b))
            .unwrap_or_default();
        for (i, case) in cases.iter().enumerate() {
            let w = windows[i];
            if !(w.first..=w.last).contains(&step) {
                continue;
            }
            let Some(j) = ids.iter().position(|id| *id == case.agent) else {
                continue;
            };
            let Some(&c) = pts.get(j) else { continue };
            centres[i].insert(step, c);
            if step == w.made {
                let r = rs.get(j).copied().unwrap_or(0.25);
                out[i].footprint = (0..=12)
                    .map(|k| {
                        let a = std::f32::consts::TAU * k as f32 / 12.0;
                        [c[0] + r * a.cos(), c[1] + r * a.sin()]
                    })
                    .collect();
            }
        }
    }
}

/// `s` with every character but ASCII letters, digits, `-`, `_` and `.`
/// replaced by `replacement`, for file names
/// (`file_safe("destine:a", '-')` is `destine-a`).
pub fn file_safe(s: &str, replacement: char) -> String {
    s.chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || matches!(c, '-' | '_' | '.') {
                c
            } else {
                replacement
            }
        })
        .collect()
}

/// Renders every worst case of `report` to `dir/worst_<rank>_<agent>_step<made>.png`
/// (see [`render_case_png`]); returns the files written.
pub fn render_worst_pngs(
    contents: &RecordingContents,
    report: &InspectReport,
    dir: &Path,
) -> Result<Vec<PathBuf>, RrdReadError> {
    std::fs::create_dir_all(dir).map_err(|e| io_err(dir, e))?;
    let geometry = read_case_geometry(&contents.path, &report.worst)?;
    let mut files = Vec::new();
    for (i, (case, g)) in report.worst.iter().zip(&geometry).enumerate() {
        let file = dir.join(format!(
            "worst_{:02}_{}_step{}.png",
            i + 1,
            file_safe(&case.agent, '_'),
            case.made_step
        ));
        render_case_png(contents, i + 1, case, g, &file)?;
        files.push(file);
    }
    Ok(files)
}

/// A moment of the ego to draw: a collision or a close call.
struct EgoMoment<'a> {
    /// The PNG's file stem.
    stem: String,
    header: [String; 2],
    ego: &'a str,
    other: &'a str,
    step: u64,
    time_s: f64,
}

/// The case that reads one vehicle's geometry at `step`.
fn ego_case(agent: &str, step: u64, time_s: f64, what: &str) -> WorstCase {
    WorstCase {
        agent: agent.to_owned(),
        made_step: step,
        made_time_s: time_s,
        matured_step: None,
        matured_time_s: None,
        behaviour: what.to_owned(),
        k6_min_fde_m: f64::NAN,
        k6_min_ade_m: None,
        k6_best_mode: None,
        k6_p_best: None,
        k6_miss: false,
        k1_min_fde_m: None,
    }
}

/// Renders the ego's collisions and closest calls of `report` to
/// `dir/ego_collision_<n>_step<k>.png` and `dir/ego_close_call_<n>_step<k>.png`:
/// the ego (blue, with its history, realized path and the modes predicted
/// for it then) and the other vehicle (purple). Returns the files written.
pub fn render_ego_pngs(
    contents: &RecordingContents,
    report: &InspectReport,
    dir: &Path,
) -> Result<Vec<PathBuf>, RrdReadError> {
    let Some(ego) = &report.ego else {
        return Ok(Vec::new());
    };
    let mut moments: Vec<EgoMoment<'_>> = Vec::new();
    for (i, c) in ego.overall.collisions.iter().enumerate() {
        moments.push(EgoMoment {
            stem: format!("ego_collision_{:02}_step{}", i + 1, c.step),
            header: [
                format!(
                    "COLLISION {} WITH {}  T={:.1}S STEP {}",
                    c.ego, c.other, c.time_s, c.step
                ),
                format!(
                    "AT FAULT {}  FOOTPRINTS {}",
                    c.at_fault.to_uppercase(),
                    if c.footprints_overlap {
                        "OVERLAP"
                    } else {
                        "APART"
                    }
                ),
            ],
            ego: &c.ego,
            other: &c.other,
            step: c.step,
            time_s: c.time_s,
        });
    }
    for (i, c) in ego.overall.closest_calls.iter().enumerate() {
        moments.push(EgoMoment {
            stem: format!("ego_close_call_{:02}_step{}", i + 1, c.step),
            header: [
                format!(
                    "CLOSE CALL {} AND {}  T={:.1}S STEP {}",
                    c.ego, c.other, c.time_s, c.step
                ),
                format!("TIME TO COLLISION {:.2}S", c.ttc_s),
            ],
            ego: &c.ego,
            other: &c.other,
            step: c.step,
            time_s: c.time_s,
        });
    }
    if moments.is_empty() {
        return Ok(Vec::new());
    }
    std::fs::create_dir_all(dir).map_err(|e| io_err(dir, e))?;
    let cases: Vec<WorstCase> = moments
        .iter()
        .flat_map(|m| {
            [
                ego_case(m.ego, m.step, m.time_s, "ego"),
                ego_case(m.other, m.step, m.time_s, "other"),
            ]
        })
        .collect();
    let geometry = read_case_geometry(&contents.path, &cases)?;
    let mut files = Vec::new();
    for (m, g) in moments.iter().zip(geometry.chunks(2)) {
        let [ego_g, other_g] = g else { continue };
        let file = dir.join(format!("{}.png", file_safe(&m.stem, '_')));
        let header = [m.header[0].as_str(), m.header[1].as_str()];
        render_png(contents, ego_g, None, &[other_g], header, &file)?;
        files.push(file);
    }
    Ok(files)
}

const PNG_W: u32 = 800;
const PLOT_H: u32 = 800;
const HEADER_H: u32 = 64;

/// Maps world metres to pixels of the plot area (north up).
#[derive(Debug, Clone, Copy)]
struct View {
    cx: f32,
    cy: f32,
    px_per_m: f32,
    half_m: f32,
}

impl View {
    fn around(g: &CaseGeometry) -> View {
        let pts = g
            .footprint
            .iter()
            .chain(&g.history)
            .chain(g.modes.iter().flatten())
            .chain(&g.goals)
            .chain(&g.realized)
            .filter(|p| p[0].is_finite() && p[1].is_finite());
        let (mut lo, mut hi) = ([f32::INFINITY; 2], [f32::NEG_INFINITY; 2]);
        for p in pts {
            for d in 0..2 {
                lo[d] = lo[d].min(p[d]);
                hi[d] = hi[d].max(p[d]);
            }
        }
        if !(lo[0] <= hi[0] && lo[1] <= hi[1]) {
            lo = [0.0; 2];
            hi = [0.0; 2];
        }
        let half_m = ((hi[0] - lo[0]).max(hi[1] - lo[1]) / 2.0 + 8.0).max(20.0);
        View {
            cx: (lo[0] + hi[0]) / 2.0,
            cy: (lo[1] + hi[1]) / 2.0,
            px_per_m: PNG_W as f32 / (2.0 * half_m),
            half_m,
        }
    }

    fn px(&self, p: [f32; 2]) -> (f32, f32) {
        (
            PNG_W as f32 / 2.0 + (p[0] - self.cx) * self.px_per_m,
            HEADER_H as f32 + PLOT_H as f32 / 2.0 - (p[1] - self.cy) * self.px_per_m,
        )
    }

    /// Whether a strip's bounding box meets the view.
    fn sees(&self, strip: &[[f32; 2]]) -> bool {
        let r = self.half_m * 1.2;
        let (mut lo, mut hi) = ([f32::INFINITY; 2], [f32::NEG_INFINITY; 2]);
        for p in strip {
            for d in 0..2 {
                lo[d] = lo[d].min(p[d]);
                hi[d] = hi[d].max(p[d]);
            }
        }
        lo[0] <= self.cx + r && hi[0] >= self.cx - r && lo[1] <= self.cy + r && hi[1] >= self.cy - r
    }

    fn path(&self, strip: &[[f32; 2]], close: bool) -> Option<tiny_skia::Path> {
        let mut pb = tiny_skia::PathBuilder::new();
        let mut pts = strip
            .iter()
            .filter(|p| p[0].is_finite() && p[1].is_finite());
        let first = pts.next()?;
        let (x, y) = self.px(*first);
        pb.move_to(x, y);
        for p in pts {
            let (x, y) = self.px(*p);
            pb.line_to(x, y);
        }
        if close {
            pb.close();
        }
        pb.finish()
    }
}

fn paint(rgba: [u8; 4]) -> tiny_skia::Paint<'static> {
    let mut p = tiny_skia::Paint::default();
    p.set_color_rgba8(rgba[0], rgba[1], rgba[2], rgba[3]);
    p.anti_alias = true;
    p
}

fn stroke(width_px: f32) -> tiny_skia::Stroke {
    tiny_skia::Stroke {
        width: width_px,
        line_cap: tiny_skia::LineCap::Round,
        line_join: tiny_skia::LineJoin::Round,
        ..tiny_skia::Stroke::default()
    }
}

fn draw_strip(pm: &mut tiny_skia::Pixmap, v: &View, strip: &[[f32; 2]], rgba: [u8; 4], w: f32) {
    if let Some(path) = v.path(strip, false) {
        pm.stroke_path(
            &path,
            &paint(rgba),
            &stroke(w),
            tiny_skia::Transform::identity(),
            None,
        );
    }
}

fn draw_dot(pm: &mut tiny_skia::Pixmap, x: f32, y: f32, r: f32, fill: [u8; 4], edge: [u8; 4]) {
    if let Some(c) = tiny_skia::PathBuilder::from_circle(x, y, r) {
        let id = tiny_skia::Transform::identity();
        pm.fill_path(&c, &paint(fill), tiny_skia::FillRule::Winding, id, None);
        pm.stroke_path(&c, &paint(edge), &stroke(1.5), id, None);
    }
}

/// 5x7 glyphs (rows top to bottom, bit 4 = leftmost column).
fn glyph(c: char) -> [u8; 7] {
    match c.to_ascii_uppercase() {
        '0' => [14, 17, 19, 21, 25, 17, 14],
        '1' => [4, 12, 4, 4, 4, 4, 14],
        '2' => [14, 17, 1, 2, 4, 8, 31],
        '3' => [31, 2, 4, 2, 1, 17, 14],
        '4' => [2, 6, 10, 18, 31, 2, 2],
        '5' => [31, 16, 30, 1, 1, 17, 14],
        '6' => [6, 8, 16, 30, 17, 17, 14],
        '7' => [31, 1, 2, 4, 8, 8, 8],
        '8' => [14, 17, 17, 14, 17, 17, 14],
        '9' => [14, 17, 17, 15, 1, 2, 12],
        'A' => [14, 17, 17, 31, 17, 17, 17],
        'B' => [30, 17, 17, 30, 17, 17, 30],
        'C' => [14, 17, 16, 16, 16, 17, 14],
        'D' => [28, 18, 17, 17, 17, 18, 28],
        'E' => [31, 16, 16, 30, 16, 16, 31],
        'F' => [31, 16, 16, 30, 16, 16, 16],
        'G' => [14, 17, 16, 23, 17, 17, 15],
        'H' => [17, 17, 17, 31, 17, 17, 17],
        'I' => [14, 4, 4, 4, 4, 4, 14],
        'J' => [7, 2, 2, 2, 2, 18, 12],
        'K' => [17, 18, 20, 24, 20, 18, 17],
        'L' => [16, 16, 16, 16, 16, 16, 31],
        'M' => [17, 27, 21, 21, 17, 17, 17],
        'N' => [17, 17, 25, 21, 19, 17, 17],
        'O' => [14, 17, 17, 17, 17, 17, 14],
        'P' => [30, 17, 17, 30, 16, 16, 16],
        'Q' => [14, 17, 17, 17, 21, 18, 13],
        'R' => [30, 17, 17, 30, 20, 18, 17],
        'S' => [15, 16, 16, 14, 1, 1, 30],
        'T' => [31, 4, 4, 4, 4, 4, 4],
        'U' => [17, 17, 17, 17, 17, 17, 14],
        'V' => [17, 17, 17, 17, 17, 10, 4],
        'W' => [17, 17, 17, 21, 21, 21, 10],
        'X' => [17, 17, 10, 4, 10, 17, 17],
        'Y' => [17, 17, 17, 10, 4, 4, 4],
        'Z' => [31, 1, 2, 4, 8, 16, 31],
        ' ' => [0; 7],
        '.' => [0, 0, 0, 0, 0, 12, 12],
        ':' => [0, 12, 12, 0, 12, 12, 0],
        '=' => [0, 0, 31, 0, 31, 0, 0],
        '-' => [0, 0, 0, 31, 0, 0, 0],
        '_' => [0, 0, 0, 0, 0, 0, 31],
        '/' => [1, 2, 2, 4, 8, 8, 16],
        '@' => [14, 17, 23, 21, 23, 16, 14],
        '(' => [2, 4, 8, 8, 8, 4, 2],
        ')' => [8, 4, 2, 2, 2, 4, 8],
        '%' => [24, 25, 2, 4, 8, 19, 3],
        ',' => [0, 0, 0, 0, 12, 4, 8],
        '#' => [10, 10, 31, 10, 31, 10, 10],
        '+' => [0, 4, 4, 31, 4, 4, 0],
        _ => [14, 17, 1, 2, 4, 0, 4],
    }
}

/// Draws `text` with its top-left corner at `(x, y)`, `scale` pixels a dot.
fn draw_text(pm: &mut tiny_skia::Pixmap, x: f32, y: f32, scale: f32, text: &str, rgba: [u8; 4]) {
    let p = paint(rgba);
    for (i, c) in text.chars().enumerate() {
        let gx = x + i as f32 * 6.0 * scale;
        for (row, bits) in glyph(c).iter().enumerate() {
            for col in 0..5 {
                if bits & (1 << (4 - col)) != 0 {
                    if let Some(r) = tiny_skia::Rect::from_xywh(
                        gx + col as f32 * scale,
                        y + row as f32 * scale,
                        scale,
                        scale,
                    ) {
                        pm.fill_rect(r, &p, tiny_skia::Transform::identity(), None);
                    }
                }
            }
        }
    }
}

fn fmt_m(v: Option<f64>) -> String {
    v.map_or_else(|| "-".to_owned(), |v| format!("{v:.2}"))
}

/// Renders one case to a PNG: the map near the agent (drivable outlines,
/// lane centre lines), its box and history at the made step, its K modes
/// (opacity as logged; the best K = 6 mode thicker), the goals and the
/// realized path, a scale bar, and a header with the case's numbers.
pub fn render_case_png(
    contents: &RecordingContents,
    rank: usize,
    case: &WorstCase,
    g: &CaseGeometry,
    out: &Path,
) -> Result<(), RrdReadError> {
    let line1 = format!(
        "#{rank} {}  T={:.1}S STEP {}  {}",
        case.agent, case.made_time_s, case.made_step, case.behaviour
    );
    let line2 = format!(
        "MINFDE@6 {:.2}M  MINADE@6 {}M  MINFDE@1 {}M  PBEST {}",
        case.k6_min_fde_m,
        fmt_m(case.k6_min_ade_m),
        fmt_m(case.k1_min_fde_m),
        fmt_m(case.k6_p_best)
    );
    render_png(contents, g, case.k6_best_mode, &[], [&line1, &line2], out)
}

/// Renders `g` (as [`render_case_png`] does) with `others` drawn beside it
/// (their boxes at the made step and paths, in purple) under a two-line
/// header.
fn render_png(
    contents: &RecordingContents,
    g: &CaseGeometry,
    best_mode: Option<usize>,
    others: &[&CaseGeometry],
    header: [&str; 2],
    out: &Path,
) -> Result<(), RrdReadError> {
    let render_err = |message: String| RrdReadError::Render {
        path: out.display().to_string(),
        message,
    };
    let mut pm = tiny_skia::Pixmap::new(PNG_W, HEADER_H + PLOT_H)
        .ok_or_else(|| render_err("cannot allocate the image".to_owned()))?;
    pm.fill(tiny_skia::Color::WHITE);
    let v = View::around(g);
    let id = tiny_skia::Transform::identity();

    for outline in contents.map_drivable.iter().filter(|s| v.sees(s)) {
        if let Some(path) = v.path(outline, true) {
            pm.fill_path(
                &path,
                &paint([232, 232, 232, 255]),
                tiny_skia::FillRule::Winding,
                id,
                None,
            );
            pm.stroke_path(&path, &paint([150, 150, 150, 255]), &stroke(1.0), id, None);
        }
    }
    for lane in contents.map_lanes.iter().filter(|s| v.sees(s)) {
        draw_strip(&mut pm, &v, lane, [185, 185, 200, 255], 1.0);
    }
    let draw_box = |pm: &mut tiny_skia::Pixmap, outline: &[[f32; 2]], fill, edge| {
        if let Some(path) = v.path(outline, true) {
            pm.fill_path(&path, &paint(fill), tiny_skia::FillRule::Winding, id, None);
            pm.stroke_path(&path, &paint(edge), &stroke(1.5), id, None);
        }
    };
    draw_box(
        &mut pm,
        &g.footprint,
        [66, 135, 245, 200],
        [20, 60, 160, 255],
    );
    for o in others {
        draw_box(
            &mut pm,
            &o.footprint,
            [150, 60, 200, 200],
            [80, 20, 120, 255],
        );
        draw_strip(&mut pm, &v, &o.history, [120, 80, 150, 255], 2.5);
        draw_strip(&mut pm, &v, &o.realized, [150, 60, 200, 255], 2.5);
    }
    draw_strip(&mut pm, &v, &g.history, [60, 60, 60, 255], 3.0);
    for (k, mode) in g.modes.iter().enumerate() {
        // The recorder logs alpha = 40 + 215 p; stretch it to stay visible.
        let logged = f32::from(g.mode_alpha.get(k).copied().unwrap_or(255));
        let alpha = (110.0 + (logged - 40.0).max(0.0) * 145.0 / 215.0).min(255.0) as u8;
        let best = best_mode == Some(k);
        let (color, width) = if best {
            ([190, 20, 40, 255], 4.5)
        } else {
            ([240, 110, 20, alpha], 2.5)
        };
        draw_strip(&mut pm, &v, mode, color, width);
        if let Some(&end) = mode.last() {
            let (x, y) = v.px(end);
            draw_dot(&mut pm, x, y, 3.0, color, color);
        }
    }
    draw_strip(&mut pm, &v, &g.realized, [30, 160, 80, 255], 3.5);
    if let Some(&end) = g.realized.last() {
        let (x, y) = v.px(end);
        draw_dot(&mut pm, x, y, 5.0, [30, 160, 80, 255], [10, 80, 40, 255]);
    }
    for goal in &g.goals {
        let (x, y) = v.px(*goal);
        draw_dot(&mut pm, x, y, 5.0, [255, 200, 0, 255], [120, 90, 0, 255]);
    }

    // Scale bar: a round length near a fifth of the width.
    let target_m = v.half_m * 2.0 / 5.0;
    let bar_m = [
        1.0f32, 2.0, 5.0, 10.0, 20.0, 50.0, 100.0, 200.0, 500.0, 1000.0,
    ]
    .into_iter()
    .rev()
    .find(|&b| b <= target_m)
    .unwrap_or(1.0);
    let (x0, y0) = (20.0, (HEADER_H + PLOT_H) as f32 - 24.0);
    let x1 = x0 + bar_m * v.px_per_m;
    let mut pb = tiny_skia::PathBuilder::new();
    pb.move_to(x0, y0);
    pb.line_to(x1, y0);
    if let Some(path) = pb.finish() {
        pm.stroke_path(&path, &paint([0, 0, 0, 255]), &stroke(3.0), id, None);
    }
    draw_text(
        &mut pm,
        x0,
        y0 - 20.0,
        2.0,
        &format!("{bar_m} M"),
        [0, 0, 0, 255],
    );

    // Header.
    if let Some(r) = tiny_skia::Rect::from_xywh(0.0, 0.0, PNG_W as f32, HEADER_H as f32) {
        pm.fill_rect(r, &paint([245, 245, 250, 255]), id, None);
    }
    let black = [20, 20, 20, 255];
    draw_text(&mut pm, 8.0, 6.0, 2.0, header[0], black);
    draw_text(&mut pm, 8.0, 24.0, 2.0, header[1], black);
    let legend: [(&str, [u8; 4]); 5] = [
        ("HISTORY", [60, 60, 60, 255]),
        ("MODES", [240, 110, 20, 255]),
        ("BEST MODE", [190, 20, 40, 255]),
        ("REALIZED", [30, 160, 80, 255]),
        ("GOALS", [230, 180, 0, 255]),
    ];
    let mut lx = 8.0;
    for (name, color) in legend {
        if let Some(r) = tiny_skia::Rect::from_xywh(lx, 44.0, 14.0, 12.0) {
            pm.fill_rect(r, &paint(color), id, None);
        }
        draw_text(&mut pm, lx + 20.0, 44.0, 1.7, name, black);
        lx += 20.0 + name.len() as f32 * 6.0 * 1.7 + 24.0;
    }
    if g.modes.is_empty() && g.realized.is_empty() {
        draw_text(
            &mut pm,
            240.0,
            400.0,
            2.0,
            "NO GEOMETRY IN THE RECORDING",
            [200, 0, 0, 255],
        );
    }
    pm.save_png(out).map_err(|e| render_err(e.to_string()))
}
