//! Solids, friction and discharge inflows (issue 12): each check can fail.

use std::sync::atomic::AtomicBool;

use mpflow_solver::{Report, Scene, Silent, Simulation};

fn case(name: &str, overrides: &[&str]) -> Scene {
    let path = format!("{}/../cases/{name}.toml", env!("CARGO_MANIFEST_DIR"));
    Scene::from_toml_file(std::path::Path::new(&path)).unwrap().with_overrides(overrides).unwrap()
}

fn run(scene: &Scene) -> Report {
    mpflow_solver::run(scene, &mut Silent, &AtomicBool::new(false)).unwrap()
}

fn metric(r: &Report, name: &str) -> f64 {
    r.metrics.iter().find(|m| m.name == name).unwrap_or_else(|| panic!("no metric {name}")).value
}

/// The free overfall with its channel bed and drop face given as a polygon
/// solid (grid-aligned: no cut cells) is the box overfall: the solid's walls
/// along its own normals are the axis walls, its convex corner (the brink)
/// is free like the box's re-entrant corner.
#[test]
fn overfall_with_a_polygon_drop_is_the_box_overfall() {
    let o = ["mesh.cell=0.03", "time.end=1.0"];
    let boxes = run(&case("free-overfall", &o));
    let polygon = run(&case("free-overfall-polygon", &o));
    let (a, b) = (metric(&boxes, "brink_depth"), metric(&polygon, "brink_depth"));
    println!("brink depth: boxes {a:.6} m, polygon {b:.6} m");
    assert!((a - b).abs() <= 0.003 * a, "{a} vs {b}");
    assert!(metric(&polygon, "mass_balance") < 1e-9);
}

/// Frictionless 30° slope: the centroid accelerates at g sin 30° along it.
#[test]
fn slope_slide_accelerates_at_g_sin_30() {
    for (dim, cell) in [("2", "0.02"), ("2", "0.01")] {
        let r = run(&case("slope-slide", &[&format!("dimension={dim}"), &format!("mesh.cell={cell}")]));
        let a = metric(&r, "centroid_acceleration");
        println!("{dim}D, cell {cell}: centroid acceleration {a:.4} m/s² (g sin 30° = 4.905)");
        assert!((a - 4.905).abs() < 0.02 * 4.905, "{a}");
    }
}

/// A discharge inflow supplies ρ q whatever its depth does: the mass
/// created over a run plus the volume still owed is ρ q t (to the
/// compression of the hydrostatic batches, p/K ≈ 1e-4), and the mass created
/// is within one batch of it.
#[test]
fn discharge_inflow_supplies_rho_q() {
    for (q, extra) in [(0.05, vec![]), (0.03, vec!["inflow.0.discharge=0.03", "water.0.max=[0.8, 0.15]"])] {
        let mut o = vec!["mesh.cell=0.02", "time.end=0.6"];
        o.extend(extra);
        let scene = case("broad-crested-weir", &o);
        let mut sim = Simulation::<2>::from_scene(&scene).unwrap();
        while sim.time() < 0.6 {
            sim.step().unwrap();
        }
        let inflow = &sim.boundaries().inflows[0];
        let batch = 1000.0 * inflow.discharge.as_ref().unwrap().max_depth * 0.02;
        let expected = 1000.0 * q * sim.time();
        let got = sim.boundaries().mass_in();
        let owed = 1000.0 * inflow.discharge.as_ref().unwrap().owed();
        println!("q = {q}: mass in {got:.4} kg/m + owed {owed:.4}, ρ q t = {expected:.4}, batches {}", inflow.batches);
        assert!((got + owed - expected).abs() <= 2e-4 * expected, "{got} + {owed} vs {expected}");
        assert!(expected - got >= -2e-4 * expected && expected - got <= batch, "{got} vs {expected}");
        assert!(inflow.batches > 5);
    }
}

/// A 2D case run in 3D (one cell through) passes its discharge per metre
/// of width: the weir's 0.05 m²/s over the 0.02 m board is 0.001 m³/s. Taken
/// as m³/s it was fifty times the flow here (30 kg in by 0.6 s against
/// 0.6), and the shipped weir at its own cell stopped at its sixth step.
#[test]
fn a_2d_discharge_runs_in_3d_per_metre_of_width() {
    let scene = case("broad-crested-weir", &["mesh.cell=0.02", "time.end=0.6", "dimension=3"]);
    let mut sim = Simulation::<3>::from_scene(&scene).unwrap();
    while sim.time() < 0.6 {
        sim.step().unwrap();
    }
    let inflow = &sim.boundaries().inflows[0];
    let expected = 1000.0 * 0.05 * 0.02 * sim.time();
    // The volume owed is kept per metre of width.
    let (got, owed) = (sim.boundaries().mass_in(), 1000.0 * inflow.discharge.as_ref().unwrap().owed() * 0.02);
    println!("3D: mass in {got:.5} kg + owed {owed:.5}, ρ q b t = {expected:.5}");
    assert!((got + owed - expected).abs() <= 2e-4 * expected, "{got} + {owed} vs {expected}");
}

/// A frictionless channel 2 m long, cell 0.02 m, fed by q = 0.05 m²/s
/// through a discharge inflow and held at `depth` by a hydrostatic outflow,
/// its water starting uniform at that depth and q / depth, run 3 s; `extra`
/// is appended to the scene (outputs, metrics).
fn discharge_channel(depth: f64, extra: &str) -> Scene {
    let u = 0.05 / depth;
    Scene::from_toml_str(&format!(
        r#"
        name = "discharge-channel"
        [mesh]
        cell = 0.02
        boxes = [{{ min = [0.0, 0.0], max = [2.0, 0.3] }}]
        [time]
        end = 3.0
        [[water]]
        min = [0.0, 0.0]
        max = [2.0, {depth}]
        velocity = [{u}, 0.0]
        [[inflow]]
        face = "left"
        min = [0.0, 0.0]
        max = [0.0, 0.2]
        discharge = 0.05
        [[outflow]]
        face = "right"
        min = [2.0, 0.0]
        max = [2.0, 0.3]
        pressure = "hydrostatic"
        level = {depth}
        {extra}"#
    ))
    .unwrap()
}

/// A frictionless channel fed by a discharge and held at its uniform depth
/// downstream (q = 0.05 m²/s, 0.1 m deep at 0.5 m/s) stays uniform and
/// quiet: the stream starts at the depth of the water next to the opening,
/// and above the stream the opening is a wall. Started at the critical
/// depth under a prescribed opening, the same channel ran at up to 2.4 m/s
/// within 3 s (a standing eddy at the opening) and read its depth 1 % low.
#[test]
fn a_discharge_inflow_feeds_a_uniform_channel_quietly() {
    let scene = discharge_channel(
        0.1,
        r#"
        [output]
        series = ["max_speed", "particles"]
        series_interval = 0.01
        [[metrics]]
        name = "depth"
        from = 0.2
        to = 1.8
        window = 1.0
        reference = 0.1
        "#,
    );
    let r = run(&scene);
    let depth = metric(&r, "depth");
    let fastest = r.series["max_speed"].iter().map(|s| s[1]).fold(0.0, f64::max);
    let points = r.series["particles"].iter().map(|s| s[1]).fold(0.0, f64::max);
    println!("depth {depth:.5} m, largest speed {fastest:.4} m/s, most points {points}");
    assert!((depth - 0.1).abs() < 0.002 * 0.1, "{depth}");
    assert!(fastest < 0.55, "{fastest}");
    // No rows of near-empty points: a batch holds depth / cell × 8 points per column.
    assert!(points < 1.02 * 4040.0, "{points}");
}

/// A depth read in a scene fed by a discharge has no default reference:
/// the opening reaches above the water, so its height is no depth (a
/// dyke's landward face read "94 %" against its 0.35 m opening). With no
/// inflow, or a velocity inflow, the default stays as it was.
#[test]
fn a_discharge_inflow_sets_no_default_depth_reference() {
    let depth = r#"
        [[metrics]]
        name = "depth"
        from = 0.2
        to = 1.8
        "#;
    let scene = discharge_channel(0.1, depth).with_overrides(&["time.end=0.002"]).unwrap();
    let reference = |r: &Report| r.metrics.iter().find(|m| m.name == "depth").unwrap().reference;
    assert_eq!(reference(&run(&scene)), None);
    let mut by_velocity = scene.clone();
    by_velocity.inflow[0].discharge = None;
    let by_velocity = by_velocity.with_overrides(&["inflow.0.velocity=0.5", "inflow.0.max=[0.0, 0.1]"]).unwrap();
    assert_eq!(reference(&run(&by_velocity)), Some(0.1));
}

/// A discharge inflow feeding a pool whose level lies between grid rows
/// (4.75 cells) is as quiet at its opening as in the channel: the end wall
/// starts above the cell that holds the stream's surface. With the wall
/// from the first node above the surface (the top of that cell) the
/// velocity scatter next to the opening grew to 0.024 m/s by 3 s (0.012 m/s
/// down the channel); now 0.0019 m/s (0.0044).
#[test]
fn a_discharge_inflow_between_grid_rows_is_quiet_at_its_opening() {
    let u = 0.05 / 0.095;
    let scene = discharge_channel(0.095, "");
    let mut sim = Simulation::<2>::from_scene(&scene).unwrap();
    while sim.time() < 3.0 - 1e-9 {
        sim.step().unwrap();
    }
    let p = sim.particles();
    let scatter = |lo: f64, hi: f64| {
        let (mut sum, mut n) = (0.0, 0usize);
        for (x, v) in p.x.iter().zip(&p.v) {
            if x[0] >= lo && x[0] < hi {
                sum += (v[0] - u).powi(2) + v[1].powi(2);
                n += 1;
            }
        }
        (sum / n as f64).sqrt()
    };
    let (opening, channel) = (scatter(0.0, 0.2), scatter(0.2, 1.8));
    println!("velocity scatter at 3 s: {opening:.4} m/s next to the opening, {channel:.4} m/s down the channel");
    assert!(opening < 0.005, "{opening}");
    assert!(channel < 0.008, "{channel}");
}

/// Bad solids and friction are refused, naming the field.
#[test]
fn bad_solids_are_refused_naming_the_field() {
    let base = case("trapezoid-at-rest", &[]);
    for (kv, field) in [
        ("solids.0.polygon=[[0.0, 0.0], [1.0, 0.0]]", "solids[0].polygon"),
        ("solids.0.polygon=[[0.0, 0.0], [1.0, 1.0], [1.0, 0.0], [0.0, 1.0]]", "solids[0].polygon"),
        ("solids.0.polygon=[[0.0, 0.0], [1.0, 0.0], [nan, 1.0]]", "solids[0].polygon[2][0]"),
        ("solids.0.polygon=[[5.0, 5.0], [6.0, 5.0], [6.0, 6.0]]", "solids[0].polygon"),
        ("solids.0.polygon=[[0.0, 0.0, 1.0], [1.0, 0.0], [1.0, 1.0]]", "solids[0].polygon[0]"),
        ("solids.0.stl=\"pier.stl\"", "solids[0]"),
        ("solids.1.extrude={ axis = \"y\", from = 0.0, to = 0.3 }", "solids[1].extrude"),
        ("boundary.friction={ manning = -0.01 }", "boundary.friction.manning"),
        ("boundary.friction={ manning = 0.01, roughness = 0.001 }", "boundary.friction"),
        ("solids.1.friction={ roughness = 100.0 }", "solids[1].friction.roughness"),
        ("boundary.solid_reach=9", "boundary.solid_reach"),
    ] {
        let e = base.with_overrides(&[kv]).unwrap_err();
        assert_eq!(e.field(), Some(field), "{kv}: {e}");
    }
}

/// The shipped banks moved 3.7 mm inwards (the same 1:1.5 slopes): a cut
/// that leaves one-point slivers along them.
const MOVED_BANKS: [&str; 2] = [
    "solids.0.polygon=[[-0.1,-0.05],[0.4287,-0.05],[-0.0963,0.3]]",
    "solids.1.polygon=[[1.1,-0.05],[1.1,0.29753],[0.5787,-0.05]]",
];

/// Steeper banks, 1:1.25, moved by 4.3 mm: slivers of a few thousandths
/// of an element along them.
const STEEP_BANKS: [&str; 2] = [
    "solids.0.polygon=[[-0.1,-0.05],[0.4293,-0.05],[-0.0082,0.3],[-0.1,0.3]]",
    "solids.1.polygon=[[1.1,-0.05],[1.1,0.3],[1.0168,0.3],[0.5793,-0.05]]",
];

/// The shipped banks moved 1.3 mm inwards: in 3D, slivers of a few
/// thousandths of an element around nodes deep in the banks.
const THIN_CUT_BANKS: [&str; 2] = [
    "solids.0.polygon=[[-0.1,-0.05],[0.4263,-0.05],[-0.0987,0.3],[-0.1,0.3]]",
    "solids.1.polygon=[[1.1,-0.05],[1.1,0.29913],[0.5763,-0.05]]",
];

/// Low 1:3 banks, moved by 2 mm, their tops under the water.
const LOW_BANKS: [&str; 2] = [
    "solids.0.polygon=[[-0.1,-0.05],[0.427,-0.05],[-0.1,0.12567]]",
    "solids.1.polygon=[[1.1,-0.05],[1.1,0.12433],[0.577,-0.05]]",
];

/// Water at rest in the trapezoid run for 1 s (2D, or 3D one cell thick):
/// the largest point speed on the way, and the largest pressure error
/// against ρ g (h − y) of the elements deeper than h/4 with no node under a
/// bank's wall condition and of those with one (the cut elements and the
/// uncut ones beside them).
fn trapezoid_at_rest_in<const D: usize>(overrides: &[&str]) -> (f64, f64, f64) {
    let scene = case("trapezoid-at-rest", overrides);
    let mut sim = Simulation::<D>::from_scene(&scene).unwrap();
    let mut vmax: f64 = 0.0;
    while sim.time() < 1.0 {
        sim.step().unwrap();
        vmax = vmax.max(sim.max_speed());
    }
    assert!(sim.mass_balance_error() < 1e-9);
    let (parts, mesh) = (sim.particles(), sim.mesh());
    let walled: std::collections::HashSet<usize> =
        sim.boundaries().solids.nodes.iter().map(|n| n.node as usize).collect();
    let at_bank = |e: usize| mesh.element_nodes(e)[..=D].iter().any(|n| walled.contains(n));
    let mut groups: std::collections::HashMap<usize, [f64; 3]> = Default::default();
    for i in 0..parts.len() {
        let elem = mesh.locate(&parts.x[i]).unwrap().elem;
        let (g, v) = (groups.entry(elem).or_default(), parts.volume(i));
        *g = [g[0] + v, g[1] + v * parts.x[i][1], g[2] + v * sim.pressure(i)];
    }
    let (surface, rho_g) = (0.2, 1000.0 * 9.81);
    let errors = |at: bool| {
        groups
            .iter()
            .filter(|(e, [v, vy, _])| at_bank(**e) == at && surface - vy / v >= 0.05)
            .map(|(_, [v, vy, vp])| (vp / v - rho_g * (surface - vy / v)).abs() / (rho_g * (surface - vy / v)))
            .fold(0.0, f64::max)
    };
    (vmax, errors(false), errors(true))
}

/// Water at rest against sloped walls for 1 s, 2D at the shipped cell, on
/// the shipped banks, on the same banks moved by 3.7 mm and on steeper
/// banks: no point moves faster than 1e-3 m/s, and every element deeper
/// than h/4 holds its pressure within 1 % of ρ g (h − y), along the banks
/// too (0.01 %, 0.05 % and 0.11 %). With the open parts of the cut elements
/// measured on samples, the steeper banks read 99 % (a sliver pulled apart
/// to the no-tension clamp; 4.3e-2 m/s); seeded with the pattern points
/// that fall outside the banks, whose centroid is not the open part's, the
/// first two read 3.8 % and 100 %; weighting a cut element's strain by its
/// whole volume in the strain smoothing fed a current that grew to
/// 2.5e-3 m/s (docs/VALIDATION.md, "Trapezoid at rest").
#[test]
fn trapezoid_at_rest_holds_still_in_2d() {
    let scenes = [
        ("shipped banks", &[][..]),
        ("banks moved by 3.7 mm", &MOVED_BANKS[..]),
        ("1:1.25 banks", &STEEP_BANKS),
        ("shipped banks, force smoothing 0.5", &["integration.force_smoothing=0.5"]),
    ];
    for (name, overrides) in scenes {
        let (vmax, inside, banks) = trapezoid_at_rest_in::<2>(overrides);
        println!(
            "{name}: largest speed {vmax:.2e} m/s; pressure error {:.3} % off the banks, {:.3} % at them",
            inside * 100.0,
            banks * 100.0
        );
        assert!(vmax < 1e-3, "{name}: {vmax}");
        assert!(inside < 0.01 && banks < 0.01, "{name}: {inside}, {banks}");
    }
}

/// Water seeded at rest in a cut element has its points' centroid at the
/// centroid of the element's open part, found here by sampling the element
/// on a fine lattice and keeping the samples outside the solids (the plain
/// reference), for every cut element under the surface with enough samples
/// to tell, on both cuts of the trapezoid's banks.
#[test]
fn water_in_a_cut_element_starts_centred_on_its_open_part() {
    for overrides in [&[][..], &MOVED_BANKS[..]] {
        let sim = Simulation::<2>::from_scene(&case("trapezoid-at-rest", overrides)).unwrap();
        let (geo, parts) = (sim.geometry(), sim.particles());
        let mesh = &geo.mesh;
        let h = mesh.h;
        let mut sums: std::collections::HashMap<usize, (nalgebra::Vector2<f64>, usize)> = Default::default();
        for i in 0..parts.len() {
            let e = mesh.locate(&parts.x[i]).unwrap().elem;
            let s = sums.entry(e).or_insert((nalgebra::Vector2::zeros(), 0));
            *s = (s.0 + parts.x[i], s.1 + 1);
        }
        let n = 200;
        let mut checked = 0;
        for &(e, phi) in &geo.carving.fractions {
            let e = e as usize;
            let nodes = mesh.element_nodes(e);
            let v: Vec<_> = (0..3).map(|j| mesh.node_position(nodes[j])).collect();
            if phi <= 0.0 || v.iter().any(|x| x[1] > 0.2 + 1e-9) {
                continue;
            }
            let (mut c, mut k) = (nalgebra::Vector2::zeros(), 0);
            // The centroids of the n² equal sub-triangles, up and down.
            for i in 0..n {
                for j in 0..n - i {
                    for (off, fits) in [(1.0 / 3.0, true), (2.0 / 3.0, i + j + 2 <= n)] {
                        let (a, b) = ((i as f64 + off) / n as f64, (j as f64 + off) / n as f64);
                        let x = v[0] * (1.0 - a - b) + v[1] * a + v[2] * b;
                        if fits && !geo.solids.iter().any(|s| s.contains(&x)) {
                            c += x;
                            k += 1;
                        }
                    }
                }
            }
            let Some(&(sum, count)) = sums.get(&e) else { continue };
            if k < 200 {
                continue;
            }
            let (reference, seeded) = (c / k as f64, sum / count as f64);
            assert!((seeded - reference).norm() < 0.01 * h, "element {e}: {seeded:?} against {reference:?}");
            checked += 1;
        }
        assert!(checked > 50, "{checked} cut elements checked");
    }
}

/// Water at rest against the 1:1.5 banks in 3D (cell 0.02 m, 3 s) settles
/// instead of stirring itself up: the largest point speed over the last
/// second stays below 1e-3 m/s and below that of the first (the start's
/// acoustic transient). A larger inertia for the nodes deep in a bank, the
/// rule before, fed a mode along the bank that grew from 1.6e-3 m/s in the
/// first second to 1.5e-2 m/s in the third (5.4e-4 m/s without it;
/// docs/VALIDATION.md, "Trapezoid at rest, sixth round").
#[test]
fn trapezoid_at_rest_settles_in_3d() {
    let scene = case("trapezoid-at-rest", &["dimension=3", "mesh.cell=0.02"]);
    let mut sim = Simulation::<3>::from_scene(&scene).unwrap();
    let (mut first, mut last): (f64, f64) = (0.0, 0.0);
    while sim.time() < 3.0 {
        sim.step().unwrap();
        if sim.time() <= 1.0 {
            first = first.max(sim.max_speed());
        } else if sim.time() >= 2.0 {
            last = last.max(sim.max_speed());
        }
    }
    println!("largest speed {first:.2e} m/s over the first second, {last:.2e} m/s over the third");
    assert!(last < 1e-3 && last < first, "{first}, {last}");
    assert!(sim.mass_balance_error() < 1e-9);
}

/// The same in 3D (one cell thick), at the shipped cell: every element
/// deeper than h/4 within 1 % of ρ g (h − y), no point faster than 1e-3 m/s,
/// on the shipped banks, on banks whose cut leaves slivers around nodes
/// deep in them, and on low 1:3 banks (0.013 %, 0.25 % and 0.014 %). With
/// the open parts of the cut elements measured on samples the shipped
/// banks read 4.7 %; exact, with the light nodes deep in the banks free,
/// the other two read 24 % and broke down. Steeper banks (1:1.25, moved by
/// 4.3 mm) still miss in 3D (7 %; docs/VALIDATION.md, "Trapezoid at rest,
/// ninth round"). About 1 min each on one core.
#[test]
fn trapezoid_at_rest_holds_still_in_3d() {
    let scenes =
        [("shipped banks", &[][..]), ("banks moved by 1.3 mm", &THIN_CUT_BANKS[..]), ("low 1:3 banks", &LOW_BANKS)];
    for (name, overrides) in scenes {
        let o: Vec<&str> = std::iter::once("dimension=3").chain(overrides.iter().copied()).collect();
        let (vmax, inside, banks) = trapezoid_at_rest_in::<3>(&o);
        println!(
            "{name}: largest speed {vmax:.2e} m/s; pressure error {:.3} % off the banks, {:.3} % at them",
            inside * 100.0,
            banks * 100.0
        );
        assert!(vmax < 1e-3, "{name}: {vmax}");
        assert!(inside < 0.01 && banks < 0.01, "{name}: {inside}, {banks}");
    }
}

/// Run length for the structure cases' steady state: 20 s, read over the
/// last second. The weir's pool is stationary from about 5 s on (with point
/// shifting); a steady test at 1 % fires at 3.5–5.3 s while the head is
/// still rising (+0.86 % then, +5.5 % once stationary), and one at 0.2 %
/// never fires (the pool seiches by ±1 mm), so the tests check the outflow
/// against the inflow themselves.
const STEADY: [&str; 1] = ["time.end=20"];

/// The report's outflow rate over the last window, relative to the inflow.
fn outflow_error(r: &Report) -> f64 {
    let m = r.metrics.iter().find(|m| m.name == "outflow_rate").expect("outflow_rate metric");
    (m.value - m.reference.expect("outflow_rate reference")) / m.reference.unwrap()
}

/// Broad-crested weir, frictionless, at the shipped cell (0.01 m) and at
/// steady state: the energy head upstream over the crest is H = 1.5 y_c
/// within 2 % at two discharges (about 3 min each on one core). At
/// 0.02 m (y_c three cells) H comes out 19 % high, so there is no coarse
/// variant in the default run. Measured with point shifting, the default
/// for solids (docs/VALIDATION.md, "Structures"): on 84e4d46 q = 0.05
/// misses (+4.9 to +5.3 % over 10–20 s in three runs) and q = 0.03 meets it
/// over 10–20 s in three runs of four (−0.3 to +0.8 %; the fourth settled
/// in a state 4 % higher), and its last second swings by ±2 % with the
/// pool's seiche. Without shifting the runs
/// never become steady (clumps of points on the bed grow), and readings
/// taken at 3–8 s (+0.5 %, +2.05 %) were transients with the outflow still
/// below the inflow; at cell 0.005 m H reads +11.8 % without shifting and
/// +14.1 % with, so the excess grows with refinement.
#[test]
#[ignore]
fn broad_crested_weir_head_is_one_and_a_half_critical_depths() {
    for (q, yc) in [(0.05, 0.06341), (0.03, 0.04510)] {
        let (dq, dyc) = (format!("inflow.0.discharge={q}"), format!("output.critical_depth={yc}"));
        let mut o = vec![dq.as_str(), dyc.as_str()];
        o.extend(STEADY);
        let r = run(&case("broad-crested-weir", &o));
        let (h, e) = (metric(&r, "head_over_crest"), outflow_error(&r));
        println!("q = {q}: H = {h:.5} m, 1.5 y_c = {:.5} m, outflow {:+.2} % of the inflow", 1.5 * yc, 100.0 * e);
        assert!(e.abs() < 0.01, "q = {q}: not steady, outflow {e:+.4} of the inflow");
        assert!((h - 1.5 * yc).abs() <= 0.02 * 1.5 * yc, "q = {q}: {h}");
    }
}

/// The free overfall with a polygon drop at the validation cell (0.01 m)
/// and the shipped end time: the box overfall's brink depth within 0.3 %
/// (about 1 min each).
#[test]
#[ignore]
fn overfall_with_a_polygon_drop_at_cell_001() {
    let o = ["mesh.cell=0.01"];
    let (a, b) = (
        metric(&run(&case("free-overfall", &o)), "brink_depth"),
        metric(&run(&case("free-overfall-polygon", &o)), "brink_depth"),
    );
    println!("brink depth: boxes {a:.6} m, polygon {b:.6} m");
    assert!((a - b).abs() <= 0.003 * a, "{a} vs {b}");
}

/// Broad-crested weir, frictionless, steady, cell 0.01 m: the depth over
/// the middle of the crest (x 0.95–1.15 m) against y_c within 3 %. This is
/// the issue's target; on 84e4d46 it is met at q = 0.03 in three runs of
/// four (−0.7 to +1.9 %; −6.2 % in the fourth) and missed at q = 0.05
/// (−8.0 to −8.3 %): the stream passes
/// y_c into the crest and is supercritical over its middle
/// (docs/VALIDATION.md, "Weir heads on 84e4d46").
#[test]
#[ignore]
fn broad_crested_weir_depth_on_the_crest_is_critical() {
    for (q, yc) in [(0.05, 0.06341), (0.03, 0.04510)] {
        let (dq, dyc) = (format!("inflow.0.discharge={q}"), format!("output.critical_depth={yc}"));
        let mut o = vec![dq.as_str(), dyc.as_str()];
        o.extend(STEADY);
        let r = run(&case("broad-crested-weir", &o));
        assert!(outflow_error(&r).abs() < 0.01, "q = {q}: not steady");
        let y = metric(&r, "depth");
        println!("q = {q}: depth on the crest {y:.5} m, y_c = {yc:.5} m");
        assert!((y - yc).abs() <= 0.03 * yc, "q = {q}: {y}");
    }
}

/// Uniform flow holds on a sloped bed with Manning friction: the channel of
/// `cases/sloped-channel.toml` at S = 0.004, started at its normal depth
/// y_n = 0.0927 m with the normal velocity U_n = q / y_n = 1.0787 m/s and fed
/// at that depth, keeps its mean speed over x 2–3 m at U_n (t 2.5–3 s, cell
/// 0.02 m): gravity along the bed is balanced by the bed shear of Manning's
/// law with the column's mean velocity. Measured: +0.19 %, depth −0.12 %.
/// With the stress of the bed nodes' own velocity acting on them alone (the
/// rule before) the water above the bed layer feels too little friction:
/// +1.27 % by 3 s and still speeding up, and the channel runs shallower
/// than y_n.
#[test]
fn uniform_flow_holds_at_the_manning_normal_depth() {
    let r = run(&case(
        "sloped-channel",
        &[
            "mesh.cell=0.02",
            "time.end=3.0",
            "gravity=[0.039239, -9.809922]",
            "water.0.max=[4.0, 0.0927]",
            "water.0.velocity=[1.0787, 0.0]",
            "inflow.0.min_depth=0.0927",
            "metrics=[{ name = \"depth\", from = 2.0, to = 3.0, window = 0.5, reference = 0.0927 }, \
             { name = \"mean_speed\", from = 2.0, to = 3.0, window = 0.5 }, { name = \"mass_balance\" }]",
        ],
    ));
    let (y, u) = (metric(&r, "depth"), metric(&r, "mean_speed"));
    println!("t 2.5-3.0 s over x 2-3 m: depth {y:.5} m (y_n 0.0927), mean speed {u:.5} m/s (U_n 1.0787)");
    assert!((u - 1.0787).abs() <= 0.01 * 1.0787, "mean speed {u} against U_n = 1.0787");
    assert!((y - 0.0927).abs() <= 0.03 * 0.0927, "depth {y} against y_n = 0.0927");
    assert!(metric(&r, "mass_balance") < 1e-9);
}

/// Sloped channel with Manning's n = 0.012, cell 0.01 m, fed at its normal
/// depth: the depth over x 2–3 m against Manning's normal depth within 5 %
/// at S = 0.01 (from a 0.075 m start) and 0.004 (from normal flow), 12 s
/// each (about 5 min each). Measured with the friction carried through the
/// depth: docs/VALIDATION.md, "Structures (issue 12)".
#[test]
#[ignore]
fn sloped_channel_reaches_the_manning_normal_depth() {
    let second = [
        "gravity=[0.039239, -9.809922]",
        "inflow.0.min_depth=0.0927",
        "water.0.max=[4.0, 0.0927]",
        "water.0.velocity=[1.0787, 0.0]",
    ];
    for (yn, extra) in [(0.0704, &[][..]), (0.0927, &second[..])] {
        // A tighter steady test than the weir's: at 1 % the S = 0.004 run is
        // called steady at 2.9 s while its depth still falls 0.6 mm/s.
        let mut o = vec!["time.steady={ window = 1.0, tolerance = 0.002 }", "time.end=12"];
        o.extend(extra);
        let r = run(&case("sloped-channel", &o));
        let y = metric(&r, "depth");
        println!("y_n = {yn}: depth {y:.5} m, steady at {:?} s", r.steady_at);
        assert!((y - yn).abs() <= 0.05 * yn, "y_n = {yn}: {y}");
    }
}

/// Still water beside a plate across the tank, 3D, cell 0.02 m, 0.2 s: the
/// plate given as a polygon extruded over a range (a triangle surface)
/// holds the water as the same plate given as a polygon through the
/// thickness does (largest speed 0 m/s, pressure within 4e-5 of
/// hydrostatic, both). When every edge and vertex of the surface's
/// triangles counted as a corner, the nodes on the diagonals of its flat
/// sides took no wall condition and the water ran at 0.96 m/s (301 %).
#[test]
fn a_plate_given_as_a_surface_holds_still_water_as_its_polygon_does() {
    let scene = |extrude: &str| {
        let text = format!(
            r#"
            name = "plate-at-rest"
            dimension = 3
            gravity = [0.0, -9.81, 0.0]
            [mesh]
            cell = 0.02
            boxes = [{{ min = [0.0, 0.0, 0.0], max = [0.2, 0.3, 0.1] }}]
            [time]
            end = 0.2
            [[solids]]
            polygon = [[0.08, -0.1], [0.12, -0.1], [0.12, 0.4], [0.08, 0.4]]
            {extrude}
            [[water]]
            min = [0.0, 0.0, 0.0]
            max = [0.2, 0.2, 0.1]
            stress = "hydrostatic"
            [[metrics]]
            name = "hydrostatic_error"
            [[metrics]]
            name = "max_speed"
            "#
        );
        Scene::from_toml_str(&text).unwrap()
    };
    for extrude in ["", r#"extrude = { axis = "z", from = -0.1, to = 0.2 }"#] {
        let r = run(&scene(extrude));
        let (p, v) = (metric(&r, "hydrostatic_error"), metric(&r, "max_speed"));
        assert!(p < 1e-3 && v < 1e-4, "{extrude:?}: pressure {p}, speed {v} m/s");
    }
}

/// Still water over a submerged step (2D, cell 0.02 m) and around a square
/// pier (3D, cell 0.02 m), each given as missing boxes and as a solid, and
/// around corners between grid lines (the step at cell 0.04 m, its top
/// mid-cell; piers of 12 and 48 sides whose edges pass no node), 0.3 s: every
/// point stays below 1e-3 m/s and every element deeper than a quarter of
/// the depth holds its pressure within 1 % of hydrostatic (the at-rest
/// targets of issue 12; measured 0.006 %, 0.006 %, 0.005 %, 0.004 %,
/// 0.004 %, 0.007 % and 0.049 %, every speed 1e-6 m/s or less; the build
/// before read 0.017 % and 4e-6 m/s for the polygon step, 0.56 % and
/// 1.3e-4 m/s for the prism, and broke down on the last three: 114 %,
/// 0.26 m/s; 1 417 %, 0.17 m/s; 3 499 %, 0.10 m/s).
/// The step's upstream and downstream edges and the pier's four vertical
/// edges are re-entrant corners of the water. Left free (the box rule) or
/// sliding along one face (the solids' rule) before, they were pushed into
/// the step or the pier by the water on their three open sides: at cell
/// 0.01 m the step ran at 3.9 m/s by 1 s (as boxes; 5.9 m/s as a polygon)
/// and the pier at 2.5 m/s by 0.2 s (as boxes; 1.1 m/s as a prism;
/// docs/VALIDATION.md, "Corners under water"). Corners between grid lines
/// push the nodes of the cell around them through both faces
/// (docs/VALIDATION.md, "Corners between grid lines").
#[test]
fn still_water_stays_still_around_submerged_corners() {
    let step = |solid: bool, cell: f64| {
        let (boxes, solids) = if solid {
            (
                "[{ min = [0.0, 0.0], max = [1.0, 0.3] }]",
                "[[solids]]\npolygon = [[0.4, -0.1], [0.6, -0.1], [0.6, 0.1], [0.4, 0.1]]",
            )
        } else {
            (
                "[{ min = [0.0, 0.0], max = [0.4, 0.3] }, { min = [0.6, 0.0], max = [1.0, 0.3] }, { min = [0.4, 0.1], max = [0.6, 0.3] }]",
                "",
            )
        };
        format!(
            "name = \"step\"\ndimension = 2\ngravity = [0.0, -9.81]\n[mesh]\ncell = {cell}\nboxes = {boxes}\n{solids}\n\
             [[water]]\nmin = [0.0, 0.0]\nmax = [1.0, 0.2]\nstress = \"hydrostatic\""
        )
    };
    // Piers whose vertical edges lie between grid lines: twelve sides, and
    // 48 (their edges under half a cell, cut cells with slivers).
    let round = |n: usize, r: f64, c: [f64; 2], a: f64| {
        let ring: Vec<[f64; 2]> = (0..n)
            .map(|k| {
                let a = std::f64::consts::TAU * k as f64 / n as f64 + a;
                [c[0] + r * a.cos(), c[1] + r * a.sin()]
            })
            .collect();
        format!("{ring:?}")
    };
    let pier = |solid: bool, polygon: &str| {
        let (boxes, solids) = if solid {
            (
                "[{ min = [0.0, 0.0, 0.0], max = [0.24, 0.3, 0.24] }]".to_string(),
                format!("[[solids]]\npolygon = {polygon}\nextrude = {{ axis = \"y\", from = -0.1, to = 0.4 }}"),
            )
        } else {
            (
                "[{ min = [0.0, 0.0, 0.0], max = [0.08, 0.3, 0.24] }, { min = [0.16, 0.0, 0.0], max = [0.24, 0.3, 0.24] }, \
                 { min = [0.08, 0.0, 0.0], max = [0.16, 0.3, 0.08] }, { min = [0.08, 0.0, 0.16], max = [0.16, 0.3, 0.24] }]"
                    .to_string(),
                String::new(),
            )
        };
        format!(
            "name = \"pier\"\ndimension = 3\ngravity = [0.0, -9.81, 0.0]\n[mesh]\ncell = 0.02\nboxes = {boxes}\n{solids}\n\
             [[water]]\nmin = [0.0, 0.0, 0.0]\nmax = [0.24, 0.2, 0.24]\nstress = \"hydrostatic\""
        )
    };
    let square = "[[0.08, 0.08], [0.16, 0.08], [0.16, 0.16], [0.08, 0.16]]";
    for (what, text) in [
        ("step as boxes", step(false, 0.02)),
        ("step as a polygon", step(true, 0.02)),
        // Its top edges mid-cell: corners between grid lines.
        ("step as a polygon, cell 0.04 m", step(true, 0.04)),
        ("pier as boxes", pier(false, square)),
        ("pier as a prism", pier(true, square)),
        ("twelve-sided pier", pier(true, &round(12, 0.05, [0.12, 0.12], 0.1))),
        ("48-sided pier", pier(true, &round(48, 0.06, [0.121, 0.118], 0.05))),
    ] {
        let text = format!(
            "{text}\n[time]\nend = 0.3\n[[metrics]]\nname = \"hydrostatic_error\"\n[[metrics]]\nname = \"max_speed\"\n"
        );
        let r = run(&Scene::from_toml_str(&text).unwrap());
        let (p, v) = (metric(&r, "hydrostatic_error"), metric(&r, "max_speed"));
        assert!(p < 1e-2 && v < 1e-3, "{what}: pressure {p}, speed {v} m/s");
    }
}

/// An ASCII STL of the ring `ring` in (x, z) extruded up y over `from..to`:
/// its sides as two triangles each, its caps as fans from the centroid,
/// outward normals. Coordinates are written as decimals, as CAD tools do.
fn stl_prism(ring: &[[f64; 2]], from: f64, to: f64) -> String {
    let p = |u: [f64; 2], y: f64| [u[0], y, u[1]];
    let n = ring.len();
    let c = ring.iter().fold([0.0, 0.0], |a, u| [a[0] + u[0] / n as f64, a[1] + u[1] / n as f64]);
    let mut tris = Vec::new();
    for i in 0..n {
        let (a, b) = (ring[i], ring[(i + 1) % n]);
        tris.push([p(a, from), p(b, to), p(b, from)]);
        tris.push([p(a, from), p(a, to), p(b, to)]);
        tris.push([p(c, from), p(a, from), p(b, from)]);
        tris.push([p(c, to), p(b, to), p(a, to)]);
    }
    stl_of(&tris)
}

/// An ASCII STL of the triangles `tris` (outward normals by their order).
fn stl_of(tris: &[[[f64; 3]; 3]]) -> String {
    let mut s = String::from("solid pier\n");
    for t in tris {
        s.push_str("facet normal 0 0 0\nouter loop\n");
        for v in t {
            s.push_str(&format!("vertex {} {} {}\n", v[0], v[1], v[2]));
        }
        s.push_str("endloop\nendfacet\n");
    }
    s + "endsolid pier\n"
}

/// A ball of radius `r` around `c` as the icosahedron with each triangle
/// split in four `levels` times, its vertices pushed out onto the sphere
/// (320 triangles at two levels), outward normals.
fn icosphere(c: [f64; 3], r: f64, levels: usize) -> Vec<[[f64; 3]; 3]> {
    let t = (1.0 + 5f64.sqrt()) / 2.0;
    let unit = |v: [f64; 3]| {
        let l = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
        v.map(|x| x / l)
    };
    let mut tris: Vec<[[f64; 3]; 3]> = {
        let v = [
            [-1.0, t, 0.0],
            [1.0, t, 0.0],
            [-1.0, -t, 0.0],
            [1.0, -t, 0.0],
            [0.0, -1.0, t],
            [0.0, 1.0, t],
            [0.0, -1.0, -t],
            [0.0, 1.0, -t],
            [t, 0.0, -1.0],
            [t, 0.0, 1.0],
            [-t, 0.0, -1.0],
            [-t, 0.0, 1.0],
        ]
        .map(unit);
        [
            [0, 11, 5],
            [0, 5, 1],
            [0, 1, 7],
            [0, 7, 10],
            [0, 10, 11],
            [1, 5, 9],
            [5, 11, 4],
            [11, 10, 2],
            [10, 7, 6],
            [7, 1, 8],
            [3, 9, 4],
            [3, 4, 2],
            [3, 2, 6],
            [3, 6, 8],
            [3, 8, 9],
            [4, 9, 5],
            [2, 4, 11],
            [6, 2, 10],
            [8, 6, 7],
            [9, 8, 1],
        ]
        .iter()
        .map(|f: &[usize; 3]| f.map(|i| v[i]))
        .collect()
    };
    for _ in 0..levels {
        let mid = |a: [f64; 3], b: [f64; 3]| unit([a[0] + b[0], a[1] + b[1], a[2] + b[2]]);
        tris = tris
            .iter()
            .flat_map(|&[a, b, d]| {
                let (ab, bd, da) = (mid(a, b), mid(b, d), mid(d, a));
                [[a, ab, da], [b, bd, ab], [d, da, bd], [ab, bd, da]]
            })
            .collect();
    }
    tris.iter().map(|t| t.map(|v| [c[0] + r * v[0], c[1] + r * v[1], c[2] + r * v[2]])).collect()
}

/// Still water around solids whose vertices lie in it: a 320-facet ball
/// from an STL file (its vertices between grid lines), the same ball
/// larger and standing on the bed, a block from an STL file and the same
/// block as a polygon prism, each with all eight vertices on grid nodes.
/// Measured: pressure 5.7e-5, 1.4e-3, 5.9e-5 and 5.9e-5, speeds 1e-6 m/s
/// and under. A node on a vertex was left free and both blocks' water ran
/// at 1.5 m/s (474 %); nodes near the balls' vertices took their nearest
/// face alone (152 % and 1 808 %, 1.8 and 3.2 mm/s).
#[test]
fn vertices_in_the_water_hold_it_still() {
    let dir = std::env::temp_dir().join(format!("mpflow-stl-vertices-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let square = [[0.08, 0.08], [0.16, 0.08], [0.16, 0.16], [0.08, 0.16]];
    std::fs::write(dir.join("ball.stl"), stl_of(&icosphere([0.12, 0.1, 0.12], 0.05, 2))).unwrap();
    std::fs::write(dir.join("boulder.stl"), stl_of(&icosphere([0.121, 0.05, 0.118], 0.06, 2))).unwrap();
    std::fs::write(dir.join("block.stl"), stl_prism(&square, 0.06, 0.14)).unwrap();
    let prism = "polygon = [[0.08, 0.06], [0.16, 0.06], [0.16, 0.14], [0.08, 0.14]]\n\
                 extrude = { axis = \"z\", from = 0.08, to = 0.16 }";
    let solids = [
        ("ball", "stl = \"ball.stl\""),
        ("boulder", "stl = \"boulder.stl\""),
        ("block", "stl = \"block.stl\""),
        ("prism", prism),
    ];
    for (what, solid) in solids {
        let (p, v) = still_tank(&dir, what, solid);
        println!("{what} at rest: pressure {p:.2e}, speed {v:.2e} m/s");
        assert!(p < 1e-2 && v < 1e-3, "{what} at rest: pressure {p}, speed {v} m/s");
    }
    std::fs::remove_dir_all(&dir).ok();
}

/// Still water 0.2 m deep for 0.3 s in the 0.24 × 0.3 × 0.24 m tank at
/// cell 0.02 m around the solid given by the scene lines `solid`, from a
/// scene file written in `dir` (STL paths are relative to it): its
/// `hydrostatic_error` and `max_speed`.
fn still_tank(dir: &std::path::Path, what: &str, solid: &str) -> (f64, f64) {
    let text = format!(
        "name = \"{what}\"\ndimension = 3\ngravity = [0.0, -9.81, 0.0]\n[mesh]\ncell = 0.02\n\
         boxes = [{{ min = [0.0, 0.0, 0.0], max = [0.24, 0.3, 0.24] }}]\n[[solids]]\n{solid}\n\
         [[water]]\nmin = [0.0, 0.0, 0.0]\nmax = [0.24, 0.2, 0.24]\nstress = \"hydrostatic\"\n[time]\nend = 0.3\n\
         [[metrics]]\nname = \"hydrostatic_error\"\n[[metrics]]\nname = \"max_speed\"\n"
    );
    let file = dir.join(format!("{what}.toml"));
    std::fs::write(&file, text).unwrap();
    let r = run(&Scene::from_toml_file(&file).unwrap());
    (metric(&r, "hydrostatic_error"), metric(&r, "max_speed"))
}

/// Piers read from STL files hold still water as the same piers given as
/// polygons do (`still_water_stays_still_around_submerged_corners`): a
/// square one on grid lines and a twelve-sided one whose edges lie
/// between them. Read as `f32` and widened, the square's faces stood
/// 1.8e-9 m off its grid lines and the water ran at 0.12 m/s (323 %); the
/// twelve-sided one's nodes near its edges took one face (78 %).
#[test]
fn stl_piers_hold_still_water() {
    let dir = std::env::temp_dir().join(format!("mpflow-stl-piers-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let square = [[0.08, 0.08], [0.16, 0.08], [0.16, 0.16], [0.08, 0.16]];
    let twelve: Vec<[f64; 2]> = (0..12)
        .map(|k| {
            let a = std::f64::consts::TAU * k as f64 / 12.0 + 0.1;
            [0.12 + 0.05 * a.cos(), 0.12 + 0.05 * a.sin()]
        })
        .collect();
    for (what, ring) in [("square", square.to_vec()), ("twelve", twelve)] {
        std::fs::write(dir.join(format!("{what}.stl")), stl_prism(&ring, -0.1, 0.4)).unwrap();
        let (p, v) = still_tank(&dir, what, &format!("stl = \"{what}.stl\""));
        println!("{what} pier from STL: pressure {p:.2e}, speed {v:.2e} m/s");
        assert!(p < 1e-2 && v < 1e-3, "{what} pier from STL: pressure {p}, speed {v} m/s");
    }
    std::fs::remove_dir_all(&dir).ok();
}

/// Still water against the trapezoid's 1:1.5 banks fills the space its
/// points claim: `packing` over the whole channel reads 1 (measured
/// 1.000000). The cells the banks cut hold water on their open part only
/// and would read below 1; none of them has its whole block of cells in
/// the water here, and the metric also leaves out every cell whose centre
/// lies within half a cell diagonal of a solid.
#[test]
fn packing_reads_one_against_sloped_banks() {
    let path = format!("{}/../cases/trapezoid-at-rest.toml", env!("CARGO_MANIFEST_DIR"));
    let text = std::fs::read_to_string(path).unwrap() + "\n[[metrics]]\nname = \"packing\"\nfrom = 0.0\nto = 1.0\n";
    let scene = Scene::from_toml_str(&text).unwrap().with_overrides(&["time.end=0.05"]).unwrap();
    let p = metric(&run(&scene), "packing");
    assert!((p - 1.0).abs() < 1e-3, "packing {p}");
}
