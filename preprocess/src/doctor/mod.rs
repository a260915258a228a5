//! `preprocess doctor`: what a recording's geometry can be trusted with,
//! measured from the data alone before any table is built (issue 34). Per
//! sequence scene, from its depth, intrinsics and transforms: the time
//! offset between the camera's stamps and the robot's ([`offset`]), and
//! the hand-eye error ([`handeye`]), both from the frame pairs' motions
//! measured from their depth ([`motion`]).
//! Scenes where a quantity cannot be observed (stills, a camera that does
//! not move, one frame) say so and why, never a number.

pub mod gate;
pub mod handeye;
pub mod motion;
pub mod offset;
pub mod report;
pub mod residual;

use crate::dataset::spill::DepthSpill;
use crate::error::PreprocessError;
use crate::plan::ScenePlan;
use crate::scanned::{scan_all, ScannedScene};
use crate::settings::ShardSettings;
use donkit_schemas::geom::Pose;
use donkit_schemas::meta::SceneKind;
use handeye::{estimate_hand_eye, HandEyeEstimate};
use offset::{estimate_offset, measure_pairs, OffsetEstimate, OffsetFrame, OffsetSearch, SearchPass};
use residual::{consistency, frame_figures, table_error_px, Consistency, FrameFigures};
use std::path::{Path, PathBuf};

/// Frames of a scene the check uses at most (evenly spread; bounded memory).
pub const MAX_FRAMES: usize = 64;

/// What the check found for one scene.
#[derive(Debug, Clone, PartialEq)]
pub struct SceneCheck {
    /// Scene id.
    pub scene: String,
    /// The camera–robot time offset, or why it cannot be measured.
    pub time_offset: Result<OffsetEstimate, String>,
    /// The hand-eye error (at the measured offset), or why it cannot be measured.
    pub hand_eye: Result<HandEyeEstimate, String>,
    /// What the figures rest on, where the motion leaves something unchecked.
    pub caveat: Option<String>,
    /// The consistency of the transforms with the depth as recorded (the
    /// `time_offset_ms` setting applied, no hand-eye correction).
    pub before: Option<Consistency>,
    /// The same after the measured offset and hand-eye correction.
    pub after: Option<Consistency>,
    /// The checked frames' figures.
    pub frames: Vec<FrameFigures>,
    /// How far the offset as recorded (the `time_offset_ms` setting, or 0)
    /// misplaces the tables' points against the measured one: the 99th
    /// percentile over the checked frames' overlapping pairs, px.
    pub recorded_offset_error_px: Option<f64>,
    /// How far the recorded hand-eye calibration misplaces them against
    /// the measured correction (at the measured offset), px, the same way.
    pub hand_eye_error_px: Option<f64>,
}

impl SceneCheck {
    fn not_measurable(scene: String, why: &str) -> Self {
        Self {
            scene,
            time_offset: Err(why.to_owned()),
            hand_eye: Err(why.to_owned()),
            caveat: None,
            before: None,
            after: None,
            frames: Vec::new(),
            recorded_offset_error_px: None,
            hand_eye_error_px: None,
        }
    }
}

/// Check every scene of `inputs`; scratch files go to `work` (removed).
pub fn check(
    inputs: &[PathBuf],
    s: &ShardSettings,
    work: &Path,
    search: &OffsetSearch,
) -> Result<Vec<SceneCheck>, PreprocessError> {
    s.validate()?;
    std::fs::create_dir_all(work).map_err(|source| PreprocessError::Output { path: work.to_owned(), source })?;
    let (mut scanned, _warnings) = scan_all(inputs, s, false)?;
    let plan = crate::plan::make_plan(&scanned, s)?;
    scanned.iter_mut().zip(&plan.scenes).map(|(sc, sp)| check_scene(sc, sp, s, work, search)).collect()
}

/// Check one scanned scene; its scratch file goes to `work` (removed).
pub fn check_scene(
    sc: &mut ScannedScene,
    sp: &ScenePlan,
    s: &ShardSettings,
    work: &Path,
    search: &OffsetSearch,
) -> Result<SceneCheck, PreprocessError> {
    let scene = sc.scene.id.to_string();
    if sc.scene.kind != SceneKind::Sequence {
        return Ok(SceneCheck::not_measurable(scene, "a stills scene: no camera motion to measure"));
    }
    if sp.geo.len() < 2 {
        let why = format!("{} frame(s) with depth, pose and calibration: two are needed", sp.geo.len());
        return Ok(SceneCheck::not_measurable(scene, &why));
    }
    // The frames used, evenly spread; only their depth is read.
    let take = sp.geo.len().min(MAX_FRAMES);
    let picked: Vec<usize> = (0..take).map(|i| i * sp.geo.len() / take).collect();
    let mut sub = sp.clone();
    sub.geo = picked.iter().map(|&g| sp.geo[g].clone()).collect();
    let mut spill = DepthSpill::build(work, sc, &sub)?;
    let depths = spill.load(&(0..take).collect::<Vec<_>>())?;
    drop(spill);
    let frames: Vec<OffsetFrame> = sub
        .geo
        .iter()
        .zip(depths)
        .map(|(f, depth)| OffsetFrame { stamp_ns: sc.scan.frames[f.frame_index].stamp_ns, k: f.k.clone(), depth })
        .collect();
    let frame_ids: Vec<String> = sub.geo.iter().map(|f| sc.scan.frames[f.frame_index].frame_id.clone()).collect();
    let world = sc.tf.world(s.world_frame.as_deref()).map_err(|e| PreprocessError::Settings {
        reason: format!("scene `{scene}`: the world frame of its transform tree: {e}"),
    })?;
    let gap = s.max_tf_gap_ns;
    let tf = &mut sc.tf;
    let mut pose_at = |i: usize, t: u64| tf.lookup(&world, &frame_ids[i], t, gap).ok();
    let recorded_ms = s.time_offset_ms.get(&sc.scan.frames[sub.geo[0].frame_index].camera).copied().unwrap_or(0.0);
    let pairs = match measure_pairs(&frames, &mut pose_at, search) {
        Ok(p) => p,
        Err(why) => {
            let frame_figs = frame_figures(&frames, &mut pose_at, recorded_ms);
            return Ok(SceneCheck { frames: frame_figs, ..SceneCheck::not_measurable(scene, &why) });
        }
    };
    // The offset and the hand-eye error pull on each other: rounds, each
    // offset measured on the poses corrected by the last hand-eye fit,
    // until the correction moves by less than 10 µm and 0.001° (at most 8).
    // The rounds refine the offset near the last one; the last estimate is
    // a full search (its cost curve and uncertainty) at the settled
    // correction.
    let mut correction = Pose::IDENTITY;
    let mut time_offset = Err(String::new());
    let mut hand_eye = Err(String::new());
    // (Whether the last estimate is a full search, and at which correction.)
    let mut last = (false, Pose::IDENTITY);
    for _ in 0..8 {
        let pass = time_offset.as_ref().map_or(SearchPass::Full, |e: &OffsetEstimate| SearchPass::Near(e.offset_ms));
        let mut corrected = |i: usize, t: u64| pose_at(i, t).map(|p| p * correction);
        time_offset = estimate_offset(&frames, &pairs, &mut corrected, search, pass);
        last = (pass == SearchPass::Full, correction);
        let applied_ms = time_offset.as_ref().map_or(0.0, |e| e.offset_ms);
        let tf_pairs: Vec<_> = pairs
            .pairs
            .iter()
            .filter_map(|p| {
                let wa = pose_at(p.a, offset::ns_at(frames[p.a].stamp_ns, applied_ms))?;
                let wb = pose_at(p.b, offset::ns_at(frames[p.b].stamp_ns, applied_ms))?;
                Some((wb.inverse() * wa, p))
            })
            .collect();
        hand_eye = estimate_hand_eye(&tf_pairs);
        let Ok(h) = &hand_eye else { break };
        let step = correction.inverse() * h.correction;
        correction = h.correction;
        let moved_m = step.translation.iter().map(|t| t * t).sum::<f64>().sqrt();
        if moved_m < 1e-5 && step.rotation.angle_rad() < 2e-5 {
            break;
        }
    }
    if time_offset.is_ok() && !(last.0 && last.1 == correction) {
        let mut corrected = |i: usize, t: u64| pose_at(i, t).map(|p| p * correction);
        time_offset = estimate_offset(&frames, &pairs, &mut corrected, search, SearchPass::Full);
    }
    // Where the motion cannot check the hand-eye calibration, the offset
    // is measured on it taken as exact, and a hand-eye error would show
    // as an offset: said with the figure.
    let caveat = (time_offset.is_ok() && hand_eye.is_err()).then(|| {
        "measured taking the recorded hand-eye calibration as exact, which this motion cannot check: a \
         hand-eye error would show here as an offset"
            .to_owned()
    });
    let before = consistency(&frames, &pairs, &mut pose_at, recorded_ms, Pose::IDENTITY);
    let after_ms = time_offset.as_ref().map_or(recorded_ms, |e| e.offset_ms);
    let after_correction = hand_eye.as_ref().map_or(Pose::IDENTITY, |h| h.correction);
    let after = consistency(&frames, &pairs, &mut pose_at, after_ms, after_correction);
    // The frames' image speed at the instants they show (the measured offset).
    let frame_figs = frame_figures(&frames, &mut pose_at, after_ms);
    let id = Pose::IDENTITY;
    let recorded_offset_error_px = time_offset
        .as_ref()
        .ok()
        .and_then(|e| table_error_px(&frames, &mut pose_at, (recorded_ms, id), (e.offset_ms, id)));
    let hand_eye_error_px = hand_eye
        .as_ref()
        .ok()
        .and_then(|h| table_error_px(&frames, &mut pose_at, (after_ms, id), (after_ms, h.correction)));
    Ok(SceneCheck {
        scene,
        time_offset,
        hand_eye,
        caveat,
        before,
        after,
        frames: frame_figs,
        recorded_offset_error_px,
        hand_eye_error_px,
    })
}
