//! Spatial queries of the road map on the committed scenarios, compressed
//! networks, and the errors bad files give.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::Instant;

use destine_predictor::SceneLane;
use destine_sim::net::{NetError, RoadMap, VehicleClass};

fn repo_root() -> PathBuf {
    let sim = PathBuf::from(env!("CARGO_MANIFEST_DIR"));
    sim.parent().map(Path::to_path_buf).unwrap_or(sim)
}

fn grid4() -> PathBuf {
    repo_root().join("scenarios/grid4/grid4.net.xml")
}

/// Every `.net.xml` of the committed scenarios.
fn scenario_nets() -> Vec<PathBuf> {
    let dir = repo_root().join("scenarios");
    let mut nets = Vec::new();
    for entry in std::fs::read_dir(&dir).unwrap() {
        let scenario = entry.unwrap().path();
        if !scenario.is_dir() {
            continue;
        }
        for file in std::fs::read_dir(&scenario).unwrap() {
            let file = file.unwrap().path();
            if file.to_string_lossy().ends_with(".net.xml") {
                nets.push(file);
            }
        }
    }
    nets.sort();
    assert!(!nets.is_empty(), "no networks under {}", dir.display());
    nets
}

/// A small deterministic generator (xorshift64*), so the tests need no
/// random-number crate and always probe the same points.
struct Points(u64);

impl Points {
    fn next_unit(&mut self) -> f64 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        let bits = self.0.wrapping_mul(0x2545_f491_4f6c_dd1d) >> 11;
        bits as f64 / (1u64 << 53) as f64
    }

    /// A point in the network's box grown by `margin_m`.
    fn in_box(&mut self, map: &RoadMap, margin_m: f64) -> [f64; 2] {
        let [x0, y0, x1, y1] = map.location().conv_boundary_m;
        let u = self.next_unit();
        let v = self.next_unit();
        [
            x0 - margin_m + u * (x1 - x0 + 2.0 * margin_m),
            y0 - margin_m + v * (y1 - y0 + 2.0 * margin_m),
        ]
    }
}

fn distance_to_polyline_m(p: [f64; 2], line: &[[f64; 2]]) -> f64 {
    line.windows(2)
        .map(|w| {
            let (a, b) = (w[0], w[1]);
            let d = [b[0] - a[0], b[1] - a[1]];
            let len2 = d[0] * d[0] + d[1] * d[1];
            let t = if len2 > 0.0 {
                (((p[0] - a[0]) * d[0] + (p[1] - a[1]) * d[1]) / len2).clamp(0.0, 1.0)
            } else {
                0.0
            };
            let q = [a[0] + t * d[0], a[1] + t * d[1]];
            (p[0] - q[0]).hypot(p[1] - q[1])
        })
        .fold(f64::INFINITY, f64::min)
}

#[test]
fn lane_centre_points_are_drivable_and_far_points_are_not() {
    for path in scenario_nets() {
        let map = RoadMap::from_file(&path).unwrap();
        let name = path.display();
        for lane in map.lanes().iter().filter(|l| l.is_drivable()) {
            for p in &lane.centerline {
                assert!(map.is_drivable(*p), "{name}: {} point {p:?}", lane.id);
            }
            // Inside the lane, near its edges, halfway along each segment.
            for w in lane.centerline.windows(2) {
                let (a, b) = (w[0], w[1]);
                let len = (b[0] - a[0]).hypot(b[1] - a[1]);
                if len < 1e-6 {
                    continue;
                }
                let n = [-(b[1] - a[1]) / len, (b[0] - a[0]) / len];
                let mid = [(a[0] + b[0]) / 2.0, (a[1] + b[1]) / 2.0];
                for side in [-0.45, 0.45] {
                    let q = [
                        mid[0] + side * lane.width_m * n[0],
                        mid[1] + side * lane.width_m * n[1],
                    ];
                    assert!(
                        map.is_drivable(q),
                        "{name}: {} near-edge point {q:?}",
                        lane.id
                    );
                }
            }
        }
        let [x0, y0, x1, y1] = map.location().conv_boundary_m;
        for far in [
            [x0 - 100.0, y0 - 100.0],
            [x1 + 100.0, y1 + 100.0],
            [x0 - 100.0, (y0 + y1) / 2.0],
            [(x0 + x1) / 2.0, y1 + 250.0],
            [1e7, -1e7],
        ] {
            assert!(
                !map.is_drivable(far),
                "{name}: far point {far:?} is drivable"
            );
            let (_, distance_m) = map.nearest_lane(far).unwrap();
            assert!(
                distance_m > 90.0,
                "{name}: {far:?} is {distance_m} m from a lane"
            );
        }
    }
}

#[test]
fn grid_blocks_are_off_road() {
    // grid4: junctions every 175 m from (100, 100); the middle of a block is
    // ~87 m from the nearest road.
    let map = RoadMap::from_file(grid4()).unwrap();
    for (i, j) in [(0.5, 0.5), (1.5, 0.5), (2.5, 2.5)] {
        let p = [100.0 + 175.0 * i, 100.0 + 175.0 * j];
        assert!(!map.is_drivable(p), "{p:?}");
        let (_, distance_m) = map.nearest_lane(p).unwrap();
        assert!(
            distance_m > 75.0 && distance_m < 90.0,
            "{p:?}: {distance_m}"
        );
    }
    // Just beside the outer lane of a road is off-road; its middle is on it.
    let lane = map.lane("A0A1_0").unwrap();
    assert_eq!(lane.width_m, 3.2);
    let (a, b) = (lane.centerline[0], lane.centerline[1]);
    let mid = [(a[0] + b[0]) / 2.0, (a[1] + b[1]) / 2.0];
    assert!(map.is_drivable(mid));
    let dir = [(b[0] - a[0]) / 175.0, (b[1] - a[1]) / 175.0];
    // Right of the rightmost lane of a road (nothing is there).
    let right = [mid[0] + dir[1] * 2.0, mid[1] - dir[0] * 2.0];
    assert!(!map.is_drivable(right), "{right:?}");
}

#[test]
fn nearest_lane_and_lanes_within_agree_with_brute_force() {
    let map = RoadMap::from_file(grid4()).unwrap();
    let mut points = Points(0x5eed_1234_abcd_0001);
    for _ in 0..300 {
        let p = points.in_box(&map, 50.0);
        let mut brute: Vec<(f64, &str)> = map
            .lanes()
            .iter()
            .map(|l| (distance_to_polyline_m(p, &l.centerline), l.id.as_str()))
            .collect();
        brute.sort_by(|a, b| a.0.total_cmp(&b.0));

        let (nearest, distance_m) = map.nearest_lane(p).unwrap();
        assert!(
            (distance_m - brute[0].0).abs() < 1e-9,
            "{p:?}: {nearest} {distance_m} vs {brute:?}"
        );

        for radius_m in [5.0, 30.0, 50.0] {
            let within = map.lanes_within(p, radius_m);
            let mut ours: Vec<&str> = within.iter().map(|l| l.as_str()).collect();
            let mut theirs: Vec<&str> = brute
                .iter()
                .filter(|(d, _)| *d <= radius_m)
                .map(|(_, id)| *id)
                .collect();
            ours.sort();
            theirs.sort();
            assert_eq!(ours, theirs, "{p:?} r={radius_m}");
            let with_distance = map.lanes_within_with_distance(p, radius_m);
            assert!(
                with_distance.windows(2).all(|w| w[0].1 <= w[1].1),
                "nearest first"
            );
        }
    }
    // Filtered: the nearest lane a bicycle may use is no nearer than any lane.
    let p = [100.0, 95.0];
    let (_, any_m) = map.nearest_lane(p).unwrap();
    let (_, bike_m) = map
        .nearest_lane_where(p, |l| l.allows(VehicleClass::Bicycle) && !l.is_internal())
        .unwrap();
    assert!(bike_m >= any_m);
    assert!(map.nearest_lane_where(p, |_| false).is_none());
}

#[test]
fn lanes_convert_to_scene_lanes() {
    let map = RoadMap::from_file(grid4()).unwrap();
    let lane = map.lane("A0A1_1").unwrap();
    let scene = SceneLane::from(lane);
    assert_eq!(scene.id, "A0A1_1");
    assert_eq!(scene.centerline, lane.centerline);
    assert_eq!(scene.width_m, lane.width_m);
    assert!(!scene.is_intersection);
    let internal = map.lanes().iter().find(|l| l.is_internal()).unwrap();
    assert!(internal.to_scene_lane().is_intersection);
    let near = map.scene_lanes_within(lane.centerline[0], 10.0);
    assert!(near.iter().any(|l| l.id == "A0A1_1"));
    // Outline: right boundary then left boundary back, 3.2 m apart.
    let outline = lane.outline();
    assert_eq!(outline.len(), 2 * lane.centerline.len());
    let (r0, l0) = (outline[0], outline[outline.len() - 1]);
    assert!(((r0[0] - l0[0]).hypot(r0[1] - l0[1]) - 3.2).abs() < 1e-9);
    // Successors go through the junction's internal lanes.
    assert!(!lane.successors.is_empty());
    for next in &lane.successors {
        let next = map.lane(next.as_str()).unwrap();
        assert!(next.is_internal());
        assert!(next.predecessors.contains(&lane.id));
    }
    assert!(map.drivable_polygons().len() > map.lanes().len());
    // Neighbours on the same edge.
    let right = map.lane("A0A1_0").unwrap();
    assert_eq!(
        map.left_neighbour(right).map(|l| l.id.as_str()),
        Some("A0A1_1")
    );
    assert!(map.right_neighbour(right).is_none());
    assert_eq!(
        map.right_neighbour(lane).map(|l| l.id.as_str()),
        Some("A0A1_0")
    );
    assert!(map.left_neighbour(lane).is_none());
}

#[test]
fn gzipped_network_reads_the_same() {
    let plain = std::fs::read(grid4()).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let gz = dir.path().join("grid4.net.xml.gz");
    let mut encoder = flate2::write::GzEncoder::new(
        std::fs::File::create(&gz).unwrap(),
        flate2::Compression::default(),
    );
    encoder.write_all(&plain).unwrap();
    encoder.finish().unwrap();

    let a = RoadMap::from_file(grid4()).unwrap();
    let b = RoadMap::from_file(&gz).unwrap();
    assert_eq!(a.lanes(), b.lanes());
    assert_eq!(a.junctions(), b.junctions());
    assert_eq!(a.location(), b.location());
    let c = RoadMap::from_reader(plain.as_slice(), "in-memory").unwrap();
    assert_eq!(a.lanes(), c.lanes());
}

/// Writes `content` as a network file and returns the error reading it.
fn error_for(name: &str, content: &[u8]) -> (NetError, PathBuf) {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join(name);
    std::fs::write(&path, content).unwrap();
    let err = RoadMap::from_file(&path).unwrap_err();
    (err, path)
}

const HEAD: &str = r#"<?xml version="1.0" encoding="UTF-8"?>
<net version="1.20">
    <location netOffset="0.00,0.00" convBoundary="0.00,0.00,100.00,0.00" origBoundary="0,0,100,0" projParameter="!"/>
"#;

fn net_with(body: &str) -> String {
    format!("{HEAD}{body}\n</net>\n")
}

#[test]
fn bad_files_give_clear_errors() {
    let missing = repo_root().join("scenarios/no-such/none.net.xml");
    let err = RoadMap::from_file(&missing).unwrap_err();
    assert!(matches!(err, NetError::Io { .. }), "{err}");
    assert!(err.to_string().contains("none.net.xml"), "{err}");

    // Truncated in the middle of an element.
    let plain = std::fs::read(grid4()).unwrap();
    let (err, path) = error_for("cut.net.xml", &plain[..plain.len() / 2]);
    let message = err.to_string();
    assert!(matches!(err, NetError::Xml { .. }), "{message}");
    assert!(message.contains(&path.display().to_string()), "{message}");

    // Mismatched end tag.
    let (err, _) = error_for(
        "tags.net.xml",
        net_with("<edge id=\"e\"></lane>").as_bytes(),
    );
    assert!(matches!(err, NetError::Xml { .. }), "{err}");

    let (err, _) = error_for("routes.xml", b"<routes><vehicle id=\"v\"/></routes>");
    assert!(matches!(err, NetError::NotANetwork { .. }), "{err}");
    assert!(err.to_string().contains("routes.xml"));

    let (err, _) = error_for("empty.net.xml", b"");
    assert!(matches!(err, NetError::NotANetwork { .. }), "{err}");

    let (err, _) = error_for("nolanes.net.xml", net_with("").as_bytes());
    assert!(matches!(err, NetError::NoLanes { .. }), "{err}");

    let lane = |attrs: &str| {
        net_with(&format!(
            "<edge id=\"e\" from=\"a\" to=\"b\"><lane id=\"e_0\" {attrs}/></edge>"
        ))
    };
    let (err, _) = error_for(
        "noshape.net.xml",
        lane(r#"index="0" speed="13.9" length="100""#).as_bytes(),
    );
    assert_eq!(
        err.to_string().rsplit_once(": ").map(|(_, m)| m),
        Some("<lane id=\"e_0\"> has no `shape` attribute"),
        "{err}"
    );

    let (err, _) = error_for(
        "badshape.net.xml",
        lane(r#"index="0" speed="13.9" length="100" shape="0,0 100,x""#).as_bytes(),
    );
    let message = err.to_string();
    assert!(
        matches!(
            err,
            NetError::BadAttribute {
                attribute: "shape",
                ..
            }
        ),
        "{message}"
    );
    assert!(
        message.contains("e_0") && message.contains("100,x"),
        "{message}"
    );

    let (err, _) = error_for(
        "onepoint.net.xml",
        lane(r#"index="0" speed="13.9" length="100" shape="0,0""#).as_bytes(),
    );
    assert!(err.to_string().contains("at least 2 points"), "{err}");

    let (err, _) = error_for(
        "speed.net.xml",
        lane(r#"index="0" speed="fast" length="100" shape="0,0 100,0""#).as_bytes(),
    );
    assert!(
        matches!(
            err,
            NetError::BadAttribute {
                attribute: "speed",
                ..
            }
        ),
        "{err}"
    );

    let (err, _) = error_for(
        "class.net.xml",
        lane(r#"index="0" speed="13.9" length="100" shape="0,0 100,0" allow="car""#).as_bytes(),
    );
    assert!(
        err.to_string().contains("unknown vehicle class `car`"),
        "{err}"
    );

    let (err, _) = error_for(
        "dup.net.xml",
        net_with(
            r#"<edge id="e"><lane id="e_0" index="0" speed="1" length="1" shape="0,0 1,0"/></edge>
               <edge id="f"><lane id="e_0" index="0" speed="1" length="1" shape="0,0 1,0"/></edge>"#,
        )
        .as_bytes(),
    );
    assert!(matches!(err, NetError::DuplicateLane { .. }), "{err}");

    // A gzip header followed by garbage.
    let (err, _) = error_for(
        "broken.net.xml.gz",
        &[0x1f, 0x8b, 8, 0, 1, 2, 3, 4, 5, 6, 7],
    );
    assert!(matches!(err, NetError::Xml { .. }), "{err}");

    // A minimal valid network reads, with the SUMO default width.
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("ok.net.xml");
    std::fs::write(
        &path,
        lane(r#"index="0" speed="13.9" length="100" shape="0,0 100,0""#),
    )
    .unwrap();
    let map = RoadMap::from_file(&path).unwrap();
    assert_eq!(map.lanes()[0].width_m, 3.2);
    assert!(map.is_drivable([50.0, 1.5]));
    assert!(!map.is_drivable([50.0, 1.7]));
    assert!(!map.is_drivable([100.1, 0.0]));
    assert!(map.is_drivable([100.0, 0.0]));
}

/// A rough timing of the queries the predictor and the metrics run every
/// step; printed, not asserted (`cargo test ... -- --nocapture`).
#[test]
fn query_timing() {
    let map = RoadMap::from_file(grid4()).unwrap();
    let mut points = Points(42);
    let probes: Vec<[f64; 2]> = (0..20_000).map(|_| points.in_box(&map, 20.0)).collect();

    let start = Instant::now();
    let mut found = 0usize;
    for p in &probes {
        found += map.lanes_within(*p, 50.0).len();
    }
    let within_us = start.elapsed().as_secs_f64() * 1e6 / probes.len() as f64;

    let start = Instant::now();
    let mut total_m = 0.0;
    for p in &probes {
        total_m += map.nearest_lane(*p).map_or(0.0, |(_, d)| d);
    }
    let nearest_us = start.elapsed().as_secs_f64() * 1e6 / probes.len() as f64;

    let start = Instant::now();
    let drivable = probes.iter().filter(|p| map.is_drivable(**p)).count();
    let drivable_us = start.elapsed().as_secs_f64() * 1e6 / probes.len() as f64;

    // Where agents are: on the lanes.
    let on_road: Vec<[f64; 2]> = (0..20_000)
        .map(|i| {
            let lane = &map.lanes()[(i * 7919) % map.lanes().len()];
            lane.centerline[i % lane.centerline.len()]
        })
        .collect();
    let start = Instant::now();
    let mut found_on_road = 0usize;
    for p in &on_road {
        found_on_road += map.lanes_within(*p, 50.0).len();
    }
    let on_road_us = start.elapsed().as_secs_f64() * 1e6 / on_road.len() as f64;
    println!(
        "grid4 on-road points: lanes_within(50 m) {on_road_us:.2} us/query ({:.1} lanes each)",
        found_on_road as f64 / on_road.len() as f64
    );
    println!(
        "grid4 ({} lanes): lanes_within(50 m) {within_us:.2} us/query ({:.1} lanes each), \
         nearest_lane {nearest_us:.2} us, is_drivable {drivable_us:.2} us ({:.0}% drivable); {total_m:.0}",
        map.lanes().len(),
        found as f64 / probes.len() as f64,
        100.0 * drivable as f64 / probes.len() as f64,
    );
}
