//! The hand-eye residual: the small rigid correction of the recorded
//! `flange → camera` that best explains the frame pairs' measured motions.
//! A correction `E` on the camera frame (the true camera pose is the
//! recorded one times `E`) turns the transforms' motion `T` of a pair into
//! `E⁻¹ T E`; the `E` that brings it onto the measured motion `M` over all
//! pairs (A's points carried by either, squared distance in metres) is
//! found by Gauss–Newton from the identity, and its uncertainty by a
//! jackknife over groups of pairs. The recording's error is `E⁻¹`.
//! Its translation is observed only through the camera's rotations: pairs
//! that rotate about one axis alone leave part of it unobservable.

#![allow(clippy::cast_precision_loss, reason = "sample counts as floats")]

use super::motion::solve6;
use super::offset::PairPoints;
use donkit_schemas::geom::{Pose, Quat};

/// The measured hand-eye error of the recording.
#[derive(Debug, Clone, PartialEq)]
pub struct HandEyeEstimate {
    /// The recorded calibration's error as a translation, mm (camera frame).
    pub translation_mm: [f64; 3],
    /// Its rotation as a rotation vector, degrees (camera frame).
    pub rotation_deg: [f64; 3],
    /// |translation|, mm.
    pub size_mm: f64,
    /// |rotation|, degrees.
    pub angle_deg: f64,
    /// Standard uncertainty of the size, mm (jackknife).
    pub sigma_mm: f64,
    /// Standard uncertainty of the angle, degrees.
    pub sigma_deg: f64,
    /// Pairs used.
    pub pairs: usize,
    /// The correction `E`: the camera's true pose is the recorded one times it.
    pub correction: Pose,
}

/// A small rigid motion from its six parameters (rotation vector, translation).
fn pose_of(xi: &[f64; 6]) -> Pose {
    let w = [xi[0], xi[1], xi[2]];
    let angle = (w[0] * w[0] + w[1] * w[1] + w[2] * w[2]).sqrt();
    let q = if angle > 0.0 { Quat::from_axis_angle(w, angle) } else { Quat::IDENTITY };
    Pose::new(q, [xi[3], xi[4], xi[5]])
}

/// The rotation vector of a pose's rotation.
fn rotation_vector(p: &Pose) -> [f64; 3] {
    let q = p.rotation;
    let s = (q.x * q.x + q.y * q.y + q.z * q.z).sqrt();
    if s < 1e-15 {
        return [0.0; 3];
    }
    let angle = 2.0 * s.atan2(q.w);
    [q.x / s * angle, q.y / s * angle, q.z / s * angle]
}

/// Points per pair in the fit.
const POINTS: usize = 60;

/// The residuals of correction `xi` on the pairs `use_pair` selects.
fn residuals(pairs: &[(Pose, &PairPoints)], use_pair: &dyn Fn(usize) -> bool, xi: &[f64; 6], out: &mut Vec<f64>) {
    out.clear();
    let e = pose_of(xi);
    let ei = e.inverse();
    for (i, (t, p)) in pairs.iter().enumerate() {
        if !use_pair(i) {
            continue;
        }
        let predicted = ei * *t * e;
        let step = (p.points.len() / POINTS).max(1);
        for x in p.points.iter().step_by(step) {
            let (a, b) = (predicted.transform_point(*x), p.b_from_a.transform_point(*x));
            out.extend([a[0] - b[0], a[1] - b[1], a[2] - b[2]]);
        }
    }
}

/// Gauss–Newton from the identity (numeric Jacobian).
fn fit(pairs: &[(Pose, &PairPoints)], use_pair: &dyn Fn(usize) -> bool) -> Option<[f64; 6]> {
    let mut xi = [0.0f64; 6];
    let (mut r0, mut r1) = (Vec::new(), Vec::new());
    for _ in 0..8 {
        residuals(pairs, use_pair, &xi, &mut r0);
        let mut cols: Vec<Vec<f64>> = Vec::with_capacity(6);
        for k in 0..6 {
            let h = 1e-6;
            let mut x = xi;
            x[k] += h;
            residuals(pairs, use_pair, &x, &mut r1);
            cols.push(r1.iter().zip(&r0).map(|(a, b)| (a - b) / h).collect());
        }
        let mut a = [[0.0f64; 6]; 6];
        let mut g = [0.0f64; 6];
        for i in 0..6 {
            for j in 0..6 {
                a[i][j] = cols[i].iter().zip(&cols[j]).map(|(x, y)| x * y).sum();
            }
            g[i] = -cols[i].iter().zip(&r0).map(|(x, y)| x * y).sum::<f64>();
        }
        let step = solve6(a, g)?;
        for k in 0..6 {
            xi[k] += step[k];
        }
        if step.iter().map(|s| s * s).sum::<f64>().sqrt() < 1e-9 {
            break;
        }
    }
    Some(xi)
}

/// The recording's hand-eye error from the pairs, each with the
/// transforms' motion `tf_b_from_a` (at the applied time offset).
pub fn estimate_hand_eye(pairs: &[(Pose, &PairPoints)]) -> Result<HandEyeEstimate, String> {
    if pairs.len() < 3 {
        return Err(format!("{} frame pair(s) with a measured motion: three are needed", pairs.len()));
    }
    // The camera must turn about more than one axis for the correction to be observable.
    let axes: Vec<[f64; 3]> = pairs
        .iter()
        .map(|(t, _)| rotation_vector(t))
        .filter(|w| (w[0] * w[0] + w[1] * w[1] + w[2] * w[2]).sqrt() > 2f64.to_radians())
        .collect();
    let spread = axes.iter().enumerate().any(|(i, a)| {
        axes[i + 1..].iter().any(|b| {
            let c = [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]];
            let (na, nb) = (a.iter().map(|x| x * x).sum::<f64>().sqrt(), b.iter().map(|x| x * x).sum::<f64>().sqrt());
            (c.iter().map(|x| x * x).sum::<f64>().sqrt() / (na * nb)) > 0.2
        })
    });
    if !spread {
        return Err(
            "the camera does not turn about two different axes by more than 2° between overlapping frames".into()
        );
    }
    let all = |_: usize| true;
    let xi = fit(pairs, &all).ok_or("the hand-eye fit is singular")?;
    let error = |xi: &[f64; 6]| {
        let e = pose_of(xi).inverse();
        let w = rotation_vector(&e);
        (e.translation.map(|t| t * 1e3), w.map(f64::to_degrees))
    };
    let (translation_mm, rotation_deg) = error(&xi);
    let norm = |v: &[f64; 3]| v.iter().map(|x| x * x).sum::<f64>().sqrt();
    let groups = 5.min(pairs.len());
    let (mut sizes, mut angles) = (Vec::new(), Vec::new());
    for g in 0..groups {
        if let Some(x) = fit(pairs, &|i| i % groups != g) {
            let (t, w) = error(&x);
            sizes.push(t);
            angles.push(w);
        }
    }
    // Jackknife of each component, summed in quadrature.
    let jack = |v: &[[f64; 3]]| {
        let n = v.len() as f64;
        (0..3)
            .map(|k| {
                let m = v.iter().map(|x| x[k]).sum::<f64>() / n;
                v.iter().map(|x| (x[k] - m).powi(2)).sum::<f64>() * (n - 1.0) / n
            })
            .sum::<f64>()
            .sqrt()
    };
    Ok(HandEyeEstimate {
        size_mm: norm(&translation_mm),
        angle_deg: norm(&rotation_deg),
        translation_mm,
        rotation_deg,
        sigma_mm: jack(&sizes),
        sigma_deg: jack(&angles),
        pairs: pairs.len(),
        correction: pose_of(&xi),
    })
}
