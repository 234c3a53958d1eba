//! Tests of the alignment: known transforms recovered, planes fixing what points leave free,
//! Wahba, plane geometry.

use super::*;

fn truth() -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::new(2.5, -1.0, 1.4),
        UnitQuaternion::from_euler_angles(0.3, -0.2, 1.9),
    )
}

/// Deterministic pseudo-random numbers in [-1, 1).
fn noise(k: usize) -> f64 {
    let x = ((k as f64 + 1.0) * 12.9898).sin() * 43758.5453;
    2.0 * (x - x.floor()) - 1.0
}

fn trajectory(n: usize, sigma: f64, outliers: &[usize]) -> Vec<PointPair> {
    let t = truth();
    (0..n)
        .map(|i| {
            let s = i as f64 / n as f64;
            let v = Vector3::new(1.5 * (3.0 * s).sin(), 0.8 * s, 0.3 * (5.0 * s).cos());
            let mut w = t.rotation * v + t.translation.vector;
            w += Vector3::new(noise(3 * i), noise(3 * i + 1), noise(3 * i + 2)) * sigma;
            if outliers.contains(&i) {
                w += Vector3::new(0.8, -0.5, 0.3);
            }
            PointPair {
                visual: v,
                world: w,
                covariance: Matrix3::identity() * sigma * sigma,
                label: PairKind::Trajectory,
            }
        })
        .collect()
}

#[test]
fn recovers_a_known_transform_despite_outliers() {
    let outliers = [3, 17, 40, 41, 77];
    let pts = trajectory(100, 0.01, &outliers);
    let a = estimate(&pts, &[], &[], &AlignOptions::default()).expect("aligns");
    let (deg, m) = a.error_to(&truth());
    assert!(deg < 0.3 && m < 0.005, "error {deg}° {m} m");
    for (k, flag) in a.inliers.iter().enumerate() {
        assert_eq!(*flag, !outliers.contains(&k), "pair {k}");
    }
    // The covariance is of the right order: the 1-sigma rotation is a fraction of a degree.
    let (st, sr) = a.std();
    assert!(st.iter().all(|s| *s > 1e-4 && *s < 0.01), "{st:?}");
    assert!(sr.iter().all(|s| *s > 1e-5 && *s < 0.01), "{sr:?}");
    // Without rejection the outliers pull the estimate off.
    let plain = estimate(
        &pts,
        &[],
        &[],
        &AlignOptions {
            huber: f64::INFINITY,
            outlier_sigma: f64::INFINITY,
            ..Default::default()
        },
    )
    .expect("aligns");
    let (_, m_plain) = plain.error_to(&truth());
    assert!(m_plain > 2.0 * m, "{m_plain} vs {m}");
}

#[test]
fn planes_fix_what_collinear_points_leave_free() {
    // Points on a line leave the rotation about it free; two walls and a floor fix it.
    let t = truth();
    let pts: Vec<PointPair> = (0..20)
        .map(|i| {
            let v = Vector3::new(0.1 * i as f64, 0.0, 0.0);
            PointPair {
                visual: v,
                world: t.rotation * v + t.translation.vector,
                covariance: Matrix3::identity() * 1e-4,
                label: PairKind::Trajectory,
            }
        })
        .collect();
    assert!(matches!(
        estimate(&pts, &[], &[], &AlignOptions::default()),
        Err(AlignError::Degenerate(_))
    ));
    let walls = [
        Plane::through(Vector3::new(0.0, 2.0, 0.0), Vector3::new(0.0, 1.0, 0.0)),
        Plane::through(Vector3::new(0.0, 0.0, -1.0), Vector3::new(0.2, 0.0, 1.0)),
    ];
    let planes: Vec<PlanePair> = walls
        .iter()
        .enumerate()
        .map(|(k, p)| PlanePair {
            visual: *p,
            // The world plane with its normal flipped for one of them: sign-free matching.
            world: if k == 0 {
                p.transformed(&t).flipped()
            } else {
                p.transformed(&t)
            },
            normal_std: 0.01,
            offset_std: 0.01,
        })
        .collect();
    // One plane of an outlier (a table top matched by mistake).
    let mut all = planes.clone();
    all.push(PlanePair {
        visual: Plane::through(Vector3::new(0.0, 0.0, 0.0), Vector3::new(1.0, 1.0, 0.0)),
        world: Plane::through(Vector3::new(5.0, 0.0, 0.0), Vector3::new(0.0, 0.0, 1.0)),
        normal_std: 0.01,
        offset_std: 0.01,
    });
    // Start the closed form with a direction (points alone are degenerate).
    let dir = DirectionPair {
        visual: walls[0].normal,
        world: t.rotation * walls[0].normal,
        std: 0.05,
    };
    let a = estimate(&pts, &all, &[dir], &AlignOptions::default()).expect("aligns");
    let (deg, m) = a.error_to(&t);
    assert!(deg < 0.01 && m < 1e-3, "{deg}° {m} m");
    assert_eq!(a.plane_inliers, 2);
}

#[test]
fn wahba_recovers_a_rotation() {
    let r = truth().rotation;
    let body = [
        Vector3::new(1.0, 0.2, 0.1),
        Vector3::new(-0.3, 1.0, 0.5),
        Vector3::new(0.1, -0.4, 1.0),
    ];
    let pairs: Vec<_> = body.iter().map(|u| (*u, r * u, 1.0)).collect();
    let q = wahba(&pairs).expect("spans");
    assert!(q.angle_to(&r) < 1e-9);
    // Two directions suffice; one does not.
    assert!(wahba(&pairs[..2]).expect("spans").angle_to(&r) < 1e-9);
    assert!(wahba(&pairs[..1]).is_none());
}

#[test]
fn plane_geometry() {
    let p = Plane::through(Vector3::new(0.0, 0.0, 3.0), Vector3::new(0.0, 0.0, 2.0));
    assert_eq!(p.offset, 3.0);
    assert_eq!(
        p.mirror(&Vector3::new(1.0, 2.0, 1.0)),
        Vector3::new(1.0, 2.0, 5.0)
    );
    let t = truth();
    let q = Vector3::new(0.3, 0.2, 3.0);
    let pt = p.transformed(&t);
    assert!(pt.distance(&(t.rotation * q + t.translation.vector)).abs() < 1e-12);
    assert!((p.flipped().distance(&q) + p.distance(&q)).abs() < 1e-15);
}
