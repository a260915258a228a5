//! The geometry check inside `preprocess shard` (issue 34): each sequence
//! scene measured ([`super::check_scene`]) before its tables are built;
//! the measured time offset applied (`check.auto_time_offset`), or, where
//! the part of it left unapplied would misplace the geometric pairs and
//! match tables by more than `check.max_offset_error_px` (by more than
//! twice the estimate's uncertainty), the run stopped with an error naming
//! the scene, the estimate and the settings; the same for a hand-eye error
//! beyond `check.max_hand_eye_error_px`; and what was measured and
//! applied, for the manifest.

use super::offset::OffsetSearch;
use super::{check_scene, SceneCheck};
use crate::error::{HandEyeRefusal, OffsetRefusal, PreprocessError};
use crate::plan::Plan;
use crate::scanned::{resolve_scene_poses, ScannedScene};
use crate::settings::ShardSettings;
use donkit_format::manifest::GeometryCheckRecord;
use donkit_schemas::meta::SceneKind;
use rayon::prelude::*;
use std::collections::BTreeMap;
use std::path::Path;

/// `x` rounded to `digits` decimals (the manifest's figures: no digits of
/// noise).
fn round(x: f64, digits: i32) -> f64 {
    let k = 10f64.powi(digits);
    (x * k).round() / k
}

/// What the check did for a run: a record per scene (None where it did not
/// run) and whether any scene's poses were looked up again at a measured
/// offset (then the plan is made again).
#[derive(Debug)]
pub struct GateResult {
    /// Per scene, in scan order.
    pub records: Vec<Option<GeometryCheckRecord>>,
    /// Poses were resolved again.
    pub re_resolved: bool,
}

/// Check every sequence scene of a run (in parallel; each scene's result
/// depends on it alone), apply or refuse, and say what was done.
pub fn gate(
    scanned: &mut [ScannedScene],
    plan: &Plan,
    s: &ShardSettings,
    work: &Path,
) -> Result<GateResult, PreprocessError> {
    if !s.check.enabled {
        return Ok(GateResult { records: vec![None; scanned.len()], re_resolved: false });
    }
    let search = OffsetSearch::default();
    let checks: Vec<Option<SceneCheck>> = scanned
        .par_iter_mut()
        .zip(plan.scenes.par_iter())
        .map(|(sc, sp)| {
            if sc.scene.kind == SceneKind::Sequence {
                check_scene(sc, sp, s, work, &search).map(Some)
            } else {
                Ok(None)
            }
        })
        .collect::<Result<_, _>>()?;
    let mut records = Vec::with_capacity(scanned.len());
    let mut re_resolved = false;
    for ((sc, sp), c) in scanned.iter_mut().zip(&plan.scenes).zip(checks) {
        let Some(c) = c else {
            records.push(None);
            continue;
        };
        // The scene's camera: that of its first frame usable by the tables.
        let camera = sp
            .geo
            .first()
            .map(|g| sc.scan.frames[g.frame_index].camera.clone())
            .or_else(|| sc.scan.frames.first().map(|f| f.camera.clone()))
            .unwrap_or_default();
        let configured = s.time_offset_ms.get(&camera).copied();
        let mut r = GeometryCheckRecord {
            time_offset_ms: None,
            time_offset_sigma_ms: None,
            offset_px_per_ms: None,
            applied_time_offset_ms: configured.unwrap_or(0.0),
            applied_from: if configured.is_some() { "time_offset_ms" } else { "none" }.to_owned(),
            residual_error_px: None,
            hand_eye_mm: None,
            hand_eye_deg: None,
            hand_eye_error_px: None,
            not_measurable: BTreeMap::new(),
            caveat: c.caveat.clone(),
        };
        match &c.hand_eye {
            Ok(h) => {
                r.hand_eye_mm = Some([round(h.size_mm, 3), round(h.sigma_mm, 3)]);
                r.hand_eye_deg = Some([round(h.angle_deg, 4), round(h.sigma_deg, 4)]);
                let error_px = c.hand_eye_error_px.unwrap_or(0.0);
                r.hand_eye_error_px = Some(round(error_px, 3));
                // Sure only beyond twice the uncertainty, in size or angle.
                let sure = |x: f64, sigma: f64| if x > 0.0 { ((x - 2.0 * sigma) / x).max(0.0) } else { 0.0 };
                let sure_px = error_px * sure(h.size_mm, h.sigma_mm).max(sure(h.angle_deg, h.sigma_deg));
                if sure_px > s.check.max_hand_eye_error_px {
                    return Err(PreprocessError::GeometryCheckHandEye(Box::new(HandEyeRefusal {
                        scene: sc.scene.id.to_string(),
                        path: sc.scene.files[0].path.clone(),
                        mm: h.size_mm,
                        sigma_mm: h.sigma_mm,
                        deg: h.angle_deg,
                        sigma_deg: h.sigma_deg,
                        error_px,
                        max_px: s.check.max_hand_eye_error_px,
                    })));
                }
            }
            Err(why) => {
                r.not_measurable.insert("hand_eye".into(), why.clone());
            }
        }
        match &c.time_offset {
            Err(why) => {
                r.not_measurable.insert("time_offset".into(), why.clone());
            }
            Ok(e) => {
                let measured = round(e.offset_ms, 3);
                r.time_offset_ms = Some(measured);
                r.time_offset_sigma_ms = Some(round(e.sigma_ms, 3));
                r.offset_px_per_ms = Some(round(e.sensitivity_px_per_ms, 4));
                if s.check.auto_time_offset {
                    r.applied_time_offset_ms = measured;
                    r.applied_from = "measured".into();
                    resolve_scene_poses(sc, s, Some(measured))?;
                    re_resolved = true;
                }
                let residual = measured - r.applied_time_offset_ms;
                // The tables' p99 error of the offset as recorded; none once
                // the measured offset is applied.
                let error_px = if s.check.auto_time_offset { 0.0 } else { c.recorded_offset_error_px.unwrap_or(0.0) };
                r.residual_error_px = Some(round(error_px, 3));
                // Refused only where the error is sure: the part of the
                // residual beyond twice the uncertainty (the error grows
                // with the residual about linearly).
                let sure = if residual.abs() > 0.0 {
                    (residual.abs() - 2.0 * e.sigma_ms).max(0.0) / residual.abs()
                } else {
                    0.0
                };
                let sure_px = error_px * sure;
                if sure_px > s.check.max_offset_error_px {
                    return Err(PreprocessError::GeometryCheck(Box::new(OffsetRefusal {
                        note: c.caveat.as_ref().map(|n| format!("; note: the offset was {n}")).unwrap_or_default(),
                        scene: sc.scene.id.to_string(),
                        path: sc.scene.files[0].path.clone(),
                        camera,
                        measured_ms: measured,
                        sigma_ms: e.sigma_ms,
                        applied_ms: r.applied_time_offset_ms,
                        residual_ms: residual,
                        error_px,
                        max_px: s.check.max_offset_error_px,
                    })));
                }
            }
        }
        records.push(Some(r));
    }
    Ok(GateResult { records, re_resolved })
}
