//! The radio channel simulator against hand-computed geometry: mirror images and delays, paths
//! removed by a reflection point off its wall or by an object in the way, a CFR whose delay
//! profile and array phases follow the signal model, the radio folder's round trip and its
//! errors, and bit-identical output for a given seed.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use datasets_synth::camera::look_at;
use datasets_synth::radio::{
    self, BaseStation, RadioConfig, RadioDataset, RadioPath, check_base_station,
    default_base_station, reflecting_surfaces, simulate, virtual_anchors,
};
use datasets_synth::scene::{Material, Object, RadioMaterial, RoomSurface, Scene, Shape};
use datasets_synth::texture::Texture;
use datasets_synth::{PRESETS, SynthConfig, synthesize};
use glam::{DMat3, DMat4, DVec3};
use std::f64::consts::{PI, TAU};

const C: f64 = radio::SPEED_OF_LIGHT;
// Surface indices of every scene (presets and `room` below).
const FLOOR: usize = 0;
const CEILING: usize = 1;
const X0: usize = 2;
const X1: usize = 3;
const Y0: usize = 4;

fn material(reflection: f64) -> Material {
    Material {
        texture: Texture::Solid,
        color_a: [0.5, 0.5, 0.5],
        color_b: [0.5, 0.5, 0.5],
        radio: RadioMaterial::new("concrete", reflection),
    }
}

/// An empty lx × ly × h room whose surfaces reflect with coefficient 0.1 (floor) … 0.6 (wall_y1).
fn room(lx: f64, ly: f64, h: f64) -> Scene {
    let s = |name: &str, normal: [f64; 3], offset: f64, r: f64| RoomSurface {
        name: name.into(),
        normal,
        offset,
        material: material(r),
    };
    Scene {
        name: "box".into(),
        seed: 0,
        size: [lx, ly, h],
        surfaces: vec![
            s("floor", [0.0, 0.0, 1.0], 0.0, 0.1),
            s("ceiling", [0.0, 0.0, -1.0], -h, 0.2),
            s("wall_x0", [1.0, 0.0, 0.0], 0.0, 0.3),
            s("wall_x1", [-1.0, 0.0, 0.0], -lx, 0.4),
            s("wall_y0", [0.0, 1.0, 0.0], 0.0, 0.5),
            s("wall_y1", [0.0, -1.0, 0.0], -ly, 0.6),
        ],
        objects: Vec::new(),
        lights: Vec::new(),
        ambient: [0.2, 0.2, 0.2],
    }
}

fn config(bs: &[[f64; 3]], max_order: usize) -> RadioConfig {
    RadioConfig {
        max_order,
        seed: Some(7),
        base_stations: bs
            .iter()
            .enumerate()
            .map(|(id, &position)| BaseStation { id, position })
            .collect(),
        ..Default::default()
    }
}

/// A camera at `eye` looking at `target`, rolled, so the body frame differs from the world's.
fn pose(eye: [f64; 3], target: [f64; 3], roll: f64) -> DMat4 {
    look_at(DVec3::from(eye), DVec3::from(target), DVec3::Z, roll)
}

fn path_via<'a>(paths: &'a [RadioPath], surfaces: &[usize]) -> Option<&'a RadioPath> {
    paths.iter().find(|p| p.surfaces == surfaces)
}

fn close(a: DVec3, b: DVec3, tol: f64) -> bool {
    (a - b).length() < tol
}

#[test]
fn virtual_anchors_are_mirror_images_and_delays_are_distances() {
    let scene = room(6.0, 4.0, 3.0);
    let bs = [1.0, 2.0, 1.5];
    let surfaces = reflecting_surfaces(&scene).unwrap();
    let vas = virtual_anchors(
        &BaseStation {
            id: 0,
            position: bs,
        },
        &surfaces,
        2,
    );
    assert_eq!(vas.len(), 1 + 6 + 30);
    let at = |s: &[usize]| DVec3::from(vas.iter().find(|v| v.surfaces == s).unwrap().position);
    // Hand-computed images in the 6 x 4 x 3 room.
    assert_eq!(at(&[]), DVec3::new(1.0, 2.0, 1.5));
    assert_eq!(at(&[FLOOR]), DVec3::new(1.0, 2.0, -1.5));
    assert_eq!(at(&[CEILING]), DVec3::new(1.0, 2.0, 4.5));
    assert_eq!(at(&[X0]), DVec3::new(-1.0, 2.0, 1.5));
    assert_eq!(at(&[X1]), DVec3::new(11.0, 2.0, 1.5));
    assert_eq!(at(&[Y0]), DVec3::new(1.0, -2.0, 1.5));
    assert_eq!(at(&[5]), DVec3::new(1.0, 6.0, 1.5));
    assert_eq!(at(&[X0, X1]), DVec3::new(13.0, 2.0, 1.5));
    assert_eq!(at(&[FLOOR, CEILING]), DVec3::new(1.0, 2.0, 7.5));
    assert_eq!(at(&[X1, Y0]), DVec3::new(11.0, -2.0, 1.5));
    // Ids: 0 = the base station, then order 1 in surface order, then order 2.
    for (k, v) in vas.iter().enumerate() {
        assert_eq!(v.id, k);
        assert_eq!(v.order, v.surfaces.len());
    }
    assert_eq!(vas[1 + X1].surfaces, vec![X1]);

    let c2w = pose([4.5, 1.2, 1.1], [0.0, 3.0, 2.0], 0.3);
    let ue = c2w.w_axis.truncate();
    let cfg = config(&[bs], 2);
    let ds = simulate(&scene, &[c2w], 30.0, &cfg, 0).unwrap();
    let paths = &ds.frames[0].paths;
    let w2c = c2w.inverse();
    // In an empty box every first-order path exists.
    assert_eq!(paths.iter().filter(|p| p.order == 1).count(), 6);
    for p in paths.iter().filter(|p| p.order <= 1) {
        let va = DVec3::from(p.va_position);
        let d = (va - ue).length();
        assert!((p.delay_s - d / C).abs() < 1e-12, "{p:?}");
        assert!((p.distance_m - d).abs() < 1e-12);
        // The reflection point lies on its plane and unfolds to the VA distance.
        let mut gain = cfg.speed_of_light / (4.0 * PI * cfg.fc_hz * d);
        let mut via = DVec3::from(bs);
        if p.order == 1 {
            let s = &surfaces[p.surfaces[0]];
            let q = DVec3::from(p.reflection_points[0]);
            assert!(s.signed_distance(q).abs() < 1e-12);
            let unfolded = (q - DVec3::from(bs)).length() + (ue - q).length();
            assert!((unfolded - d).abs() < 1e-9, "{unfolded} vs {d}");
            gain *= s.reflection_coefficient;
            via = q;
        }
        assert!((p.gain[0] - gain).abs() < 1e-15 && p.gain[1] == 0.0);
        // AoA from the point's camera coordinates (independent of R_c2w^T u).
        let v = w2c.transform_point3(via);
        let az = v.x.atan2(v.z);
        let el = (-v.y).atan2(v.x.hypot(v.z));
        assert!((p.aoa_azimuth_rad - az).abs() < 1e-9, "{p:?}");
        assert!((p.aoa_elevation_rad - el).abs() < 1e-9, "{p:?}");
    }
}

#[test]
fn reflection_point_outside_its_wall_removes_the_path() {
    // BS (3, 1, 2), UE (1, 3, 1.5): the double bounce wall_x0 then wall_y0 would hit y = 0 at
    // x = -2 (outside the wall), while wall_y0 then wall_x0 hits (2, 0, 1.875) and
    // (0, 2, 1.625).
    let scene = room(6.0, 4.0, 3.0);
    let (bs, ue) = ([3.0, 1.0, 2.0], [1.0, 3.0, 1.5]);
    let va2 = DVec3::new(-3.0, -1.0, 2.0);
    let u = DVec3::from(ue);
    let t = u.y / (u.y - va2.y);
    assert!((u + (va2 - u) * t - DVec3::new(-2.0, 0.0, 1.875)).length() < 1e-12);

    let c2w = pose(ue, [5.0, 3.0, 1.5], 0.0);
    let ds = simulate(&scene, &[c2w], 30.0, &config(&[bs], 2), 0).unwrap();
    let paths = &ds.frames[0].paths;
    assert!(path_via(paths, &[X0, Y0]).is_none(), "{paths:#?}");
    let p = path_via(paths, &[Y0, X0]).expect("the y0-then-x0 path");
    assert!(close(
        p.reflection_points[0].into(),
        DVec3::new(2.0, 0.0, 1.875),
        1e-12
    ));
    assert!(close(
        p.reflection_points[1].into(),
        DVec3::new(0.0, 2.0, 1.625),
        1e-12
    ));
    // Mirror images in perpendicular walls commute: both orders share the VA position.
    assert!(close(p.va_position.into(), va2, 1e-12));
    assert_eq!(
        path_via(paths, &[Y0, X0]).unwrap().va_position,
        [-3.0, -1.0, 2.0]
    );
    assert!((p.gain[0] - 0.5 * 0.3 * C / (4.0 * PI * 7e9 * p.distance_m)).abs() < 1e-15);
    // Its VA counts the one frame; the invalid one counts none.
    let count = |s: &[usize]| {
        ds.vas
            .iter()
            .find(|v| v.surfaces == s)
            .unwrap()
            .visible_frames
    };
    assert_eq!((count(&[Y0, X0]), count(&[X0, Y0])), (1, 0));

    // In a closed box a point off one wall is also behind another, so the side checks already
    // reject it; a reflector smaller than its wall isolates the rectangle test: a 1 m x 1 m plate
    // on wall_x1 around (y 2, z 1.5), seen via the first-order image of a BS at (3, 2, 1.5).
    let mut plates = reflecting_surfaces(&scene).unwrap();
    plates[X1].corners = [
        [6.0, 1.5, 1.0],
        [6.0, 1.5, 2.0],
        [6.0, 2.5, 2.0],
        [6.0, 2.5, 1.0],
    ];
    let walls = reflecting_surfaces(&scene).unwrap();
    let bs = BaseStation {
        id: 0,
        position: [3.0, 2.0, 1.5],
    };
    let va = &virtual_anchors(&bs, &walls, 1)[1 + X1];
    assert_eq!(va.position, [9.0, 2.0, 1.5]);
    let tracer = scene.tracer();
    let trace = |surfaces, ue: [f64; 3]| {
        radio::trace_path(&tracer, surfaces, va, bs.position.into(), ue.into())
    };
    // From (4, 2.2, 1.4) the mirror point (6, 2.12, 1.44) is on the plate; from (4, 3.5, 1.5)
    // it is (6, 2.9, 1.5), on the wall but off the plate.
    let on = trace(&plates, [4.0, 2.2, 1.4]).unwrap();
    assert!(close(on[0], DVec3::new(6.0, 2.12, 1.44), 1e-12));
    assert!(trace(&plates, [4.0, 3.5, 1.5]).is_none());
    assert!(trace(&walls, [4.0, 3.5, 1.5]).is_some());
}

#[test]
fn an_object_between_ue_and_bs_blocks_line_of_sight() {
    let mut scene = room(6.0, 4.0, 3.0);
    let (bs, ue) = ([1.0, 2.0, 1.5], [5.0, 2.0, 1.5]);
    let c2w = pose(ue, [5.0, 0.0, 1.5], 0.0);
    let cfg = config(&[bs], 1);
    let free = simulate(&scene, &[c2w], 30.0, &cfg, 0).unwrap();
    assert!(path_via(&free.frames[0].paths, &[]).is_some());
    assert_eq!(free.vas[0].visible_frames, 1);

    scene.objects.push(Object {
        name: "cabinet_0".into(),
        category: "cabinet".into(),
        item: 0,
        shape: Shape::Box {
            center: [3.0, 2.0, 1.5],
            half: [0.4, 0.4, 0.4],
            yaw: 0.3,
        },
        material: material(0.5),
    });
    let blocked = simulate(&scene, &[c2w], 30.0, &cfg, 0).unwrap();
    let paths = &blocked.frames[0].paths;
    assert!(path_via(paths, &[]).is_none(), "{paths:#?}");
    assert_eq!(blocked.vas[0].visible_frames, 0);
    // The floor bounce passes under the box and stays.
    assert!(path_via(paths, &[FLOOR]).is_some());
    // A base station inside the box, or outside the room, is refused with the reason.
    let e = simulate(&scene, &[c2w], 30.0, &config(&[[3.0, 2.0, 1.5]], 1), 0)
        .unwrap_err()
        .to_string();
    assert!(e.contains("inside object cabinet_0"), "{e}");
    let e = simulate(&scene, &[c2w], 30.0, &config(&[[7.0, 2.0, 1.5]], 1), 0)
        .unwrap_err()
        .to_string();
    assert!(e.contains("outside the room"), "{e}");
    let e = check_base_station(&scene, [3.0, 2.0, 2.05]).unwrap_err();
    assert!(e.contains("from object cabinet_0"), "{e}");
}

#[test]
fn delay_profile_of_the_cfr_peaks_at_the_true_delays() {
    // First order only (7 paths between 12 and 30 ns), so that several are isolated.
    let scene = room(7.0, 5.0, 3.0);
    let mut cfg = config(&[[1.0, 1.0, 2.2]], 1);
    cfg.snr_db = 300.0;
    let c2w = pose([4.2, 2.7, 1.4], [6.0, 4.0, 1.0], 0.2);
    let ds = simulate(&scene, &[c2w], 30.0, &cfg, 0).unwrap();
    let h = &ds.cfr(0, 0)[..cfg.subcarriers];
    let n = cfg.subcarriers;
    let pad = 8;
    let bins = pad * n;
    // IDFT with zero padding: bin k is the delay k / (pad B). A Hann window keeps the sidelobes
    // of the strong paths from pulling the peaks of the weaker ones.
    let bin = 1.0 / (pad as f64 * cfg.bandwidth_hz);
    let hann = |m: usize| 0.5 - 0.5 * (TAU * m as f64 / (n - 1) as f64).cos();
    let profile: Vec<f64> = (0..bins)
        .map(|k| {
            let (mut re, mut im) = (0.0, 0.0);
            for (m, v) in h.iter().enumerate() {
                let (s, c) = (TAU * (m * k % bins) as f64 / bins as f64).sin_cos();
                let (a, b) = (f64::from(v[0]) * hann(m), f64::from(v[1]) * hann(m));
                re += a * c - b * s;
                im += a * s + b * c;
            }
            re.hypot(im)
        })
        .collect();
    // Antenna 0 sits at r_0 off the camera centre: its delays are tau - u . r_0 / c.
    let r0 = DMat3::from_mat4(c2w) * DVec3::from(cfg.array.positions_body[0]);
    let delay = |p: &RadioPath| p.delay_s - DVec3::from(p.arrival_direction_world).dot(r0) / C;
    let mut paths: Vec<&RadioPath> = ds.frames[0].paths.iter().collect();
    paths.sort_by(|a, b| b.gain[0].total_cmp(&a.gain[0]));
    assert_eq!(paths[0].order, 0);
    let argmax = |lo: usize, hi: usize| (lo..hi).max_by(|&a, &b| profile[a].total_cmp(&profile[b]));
    let global = argmax(0, bins).unwrap();
    assert!(
        (global as f64 * bin - delay(paths[0])).abs() <= bin,
        "peak {} ns, LOS {} ns",
        global as f64 * bin * 1e9,
        delay(paths[0]) * 1e9
    );
    // The strongest paths that no comparable path comes within 3 ns of: a local peak each.
    let mut checked = 0;
    for p in paths.iter().take(6) {
        let isolated = paths.iter().all(|q| {
            std::ptr::eq(*p, *q)
                || q.gain[0] < 0.3 * p.gain[0]
                || (delay(q) - delay(p)).abs() > 3e-9
        });
        if !isolated {
            continue;
        }
        let centre = (delay(p) / bin).round() as usize;
        let k = argmax(centre - 8, centre + 9).unwrap();
        assert!(
            (k as f64 * bin - delay(p)).abs() <= bin,
            "path {:?}: peak {} ns, true {} ns",
            p.surfaces,
            k as f64 * bin * 1e9,
            delay(p) * 1e9
        );
        checked += 1;
    }
    assert!(checked >= 3, "only {checked} isolated strong paths");
}

#[test]
fn array_phases_follow_the_steering_model() {
    // Line of sight only: H[a][n] / H[0][n] = exp(j 2 pi f_n u . (r_a - r_0) / c), with u taken
    // from the stored body-frame azimuth and elevation and r in the body frame.
    let scene = room(6.0, 4.0, 3.0);
    let mut cfg = config(&[[1.0, 1.0, 2.4]], 0);
    cfg.snr_db = 300.0;
    let c2w = pose([4.0, 3.0, 1.3], [5.0, 0.5, 1.8], 0.4);
    let ds = simulate(&scene, &[c2w], 30.0, &cfg, 0).unwrap();
    let [p] = ds.frames[0].paths.as_slice() else {
        panic!("{:?}", ds.frames[0].paths)
    };
    let (az, el) = (p.aoa_azimuth_rad, p.aoa_elevation_rad);
    let ub = DVec3::new(el.cos() * az.sin(), -el.sin(), el.cos() * az.cos());
    // The body direction maps to the world direction of the base station.
    let ue = c2w.w_axis.truncate();
    let to_bs = (DVec3::new(1.0, 1.0, 2.4) - ue).normalize();
    assert!(close(DMat3::from_mat4(c2w) * ub, to_bs, 1e-12));
    let freqs = ds.frequencies();
    let n = cfg.subcarriers;
    let h = ds.cfr(0, 0);
    let r = |a: usize| DVec3::from(cfg.array.positions_body[a]);
    for a in [1, 3, 9, 13, 26] {
        for k in [0, n / 2, n - 1] {
            let (x, y) = (h[a * n + k], h[k]);
            let (xr, xi, yr, yi) = (
                f64::from(x[0]),
                f64::from(x[1]),
                f64::from(y[0]),
                f64::from(y[1]),
            );
            let phase = (xi * yr - xr * yi).atan2(xr * yr + xi * yi);
            let want = TAU * freqs[k] * ub.dot(r(a) - r(0)) / C;
            let diff = (phase - want + PI).rem_euclid(TAU) - PI;
            assert!(
                diff.abs() < 1e-4,
                "antenna {a} subcarrier {k}: {phase} vs {want}"
            );
            assert!(((xr.hypot(xi) / yr.hypot(yi)) - 1.0).abs() < 1e-5);
        }
    }
    // And the magnitude is the free-space gain.
    assert!((f64::from(h[0][0]).hypot(f64::from(h[0][1])) / p.gain[0] - 1.0).abs() < 1e-5);
}

#[test]
fn radio_folder_round_trips_and_a_truncated_cfr_is_named() {
    let scene = room(6.0, 4.0, 3.0);
    let poses: Vec<DMat4> = (0..3)
        .map(|i| pose([4.0 + 0.1 * f64::from(i), 2.5, 1.4], [0.0, 2.0, 1.5], 0.1))
        .collect();
    let mut cfg = config(&[[1.0, 1.0, 2.4], [5.0, 0.6, 0.8]], 2);
    cfg.subcarriers = 32;
    let ds = simulate(&scene, &poses, 10.0, &cfg, 0).unwrap();
    let tmp = tempfile::tempdir().unwrap();
    ds.write(tmp.path()).unwrap();
    let back = RadioDataset::read(tmp.path()).unwrap();
    assert_eq!(back, ds);
    assert_eq!(back.cfr(2, 1).len(), 27 * 32);
    assert_eq!(back.frames[2].timestamp, 0.2);
    let dir = tmp.path().join("radio");
    let bin = std::fs::read(dir.join("cfr.bin")).unwrap();
    assert_eq!(bin.len(), 3 * 2 * 27 * 32 * 8);
    // Little-endian (re, im) pairs in [frame][bs][antenna][subcarrier] order.
    let k = ((2 * 2 + 1) * 27 + 4) * 32 + 5;
    let re = f32::from_le_bytes(bin[8 * k..8 * k + 4].try_into().unwrap());
    assert_eq!(re, ds.cfr(2, 1)[4 * 32 + 5][0]);
    let header: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("cfr.json")).unwrap()).unwrap();
    assert_eq!(header["format"], "mipslam-cfr");
    assert_eq!(header["layout"], "[frame][bs][antenna][subcarrier]");
    assert_eq!(header["bytes"], bin.len());

    std::fs::write(dir.join("cfr.bin"), &bin[..bin.len() - 8]).unwrap();
    let e = RadioDataset::read(tmp.path()).unwrap_err().to_string();
    assert!(
        e.contains("cfr.bin") && e.contains(&format!("has {} bytes", bin.len() - 8)),
        "{e}"
    );
    std::fs::write(dir.join("cfr.bin"), &bin).unwrap();
    std::fs::write(dir.join("paths.json"), "{\"frames\": [").unwrap();
    let e = RadioDataset::read(tmp.path()).unwrap_err().to_string();
    assert!(e.contains("paths.json"), "{e}");
    std::fs::remove_file(dir.join("vas.json")).unwrap();
    let e = RadioDataset::read(tmp.path()).unwrap_err().to_string();
    assert!(e.contains("vas.json"), "{e}");
}

#[test]
fn same_seed_gives_bit_identical_channels() {
    let scene = Scene::preset("room0", 1).unwrap();
    let poses = datasets_synth::trajectory::generate(&scene, 20, 1, &Default::default()).unwrap();
    let cfg = RadioConfig::default();
    let a = simulate(&scene, &poses, 30.0, &cfg, 1).unwrap();
    let b = simulate(&scene, &poses, 30.0, &cfg, 1).unwrap();
    let bits = |d: &RadioDataset| -> Vec<u32> {
        d.cfr
            .iter()
            .flat_map(|h| [h[0].to_bits(), h[1].to_bits()])
            .collect()
    };
    assert_eq!(bits(&a), bits(&b));
    assert_eq!(a, b);
    // The default seed follows the sequence seed; an explicit seed replaces it.
    let c = simulate(&scene, &poses, 30.0, &cfg, 2).unwrap();
    assert_ne!(a.config.seed, c.config.seed);
    assert_ne!(bits(&a), bits(&c));
    assert_eq!(a.frames, c.frames);
    let explicit = RadioConfig {
        seed: a.config.seed,
        ..cfg
    };
    assert_eq!(
        bits(&simulate(&scene, &poses, 30.0, &explicit, 99).unwrap()),
        bits(&a)
    );
}

#[test]
fn default_base_station_is_usable_in_every_preset() {
    for &(name, _) in PRESETS {
        for seed in 0..4 {
            let scene = Scene::preset(name, seed).unwrap();
            let p = default_base_station(&scene).unwrap();
            check_base_station(&scene, p).unwrap();
            assert!((p[2] - 0.8 * scene.size[2]).abs() < 1e-12);
            assert!(scene.clearance(p.into()) >= radio::MIN_BS_CLEARANCE);
        }
    }
}

#[test]
fn synthesize_writes_the_radio_folder_atomically() {
    let tmp = tempfile::tempdir().unwrap();
    let seq = tmp.path().join("seq");
    let cfg = SynthConfig {
        frames: 3,
        scale: 0.05,
        spp: 1,
        ..Default::default()
    };
    let summary = synthesize(&cfg, &seq, false, &mut |_, _| true).unwrap();
    let r = summary.radio.unwrap();
    assert_eq!(
        (r.base_stations, r.vas_per_order.clone()),
        (1, vec![1, 6, 30])
    );
    let ds = RadioDataset::read(&seq).unwrap();
    assert_eq!(ds.num_frames(), 3);
    assert_eq!(r.cfr_bytes, 3 * 27 * 256 * 8);
    assert!(ds.config.seed.is_some() && ds.config.base_stations.len() == 1);
    assert!(ds.frames.iter().all(|f| !f.paths.is_empty()));

    // No radio folder when asked; a bad base station fails before anything is written.
    let plain = tmp.path().join("plain");
    let none = SynthConfig {
        radio: None,
        ..cfg.clone()
    };
    assert!(
        synthesize(&none, &plain, false, &mut |_, _| true)
            .unwrap()
            .radio
            .is_none()
    );
    assert!(!plain.join("radio").exists());
    let bad_out = tmp.path().join("bad");
    let bad = SynthConfig {
        radio: Some(config(&[[100.0, 1.0, 1.0]], 2)),
        ..cfg
    };
    let e = synthesize(&bad, &bad_out, false, &mut |_, _| true)
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("base station 0") && e.contains("outside the room"),
        "{e}"
    );
    assert!(!bad_out.exists());
    let stray = std::fs::read_dir(tmp.path()).unwrap().count();
    assert_eq!(stray, 2);
}
