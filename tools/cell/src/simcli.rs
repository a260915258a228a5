//! The `simcell` command: write simulated scenes as MCAP files, or draw a
//! contact sheet of what the cameras see.

use anyhow::Context;
use donkit_sim::cell::{default_scenes, CellSettings, SceneSpec, SimScene};
use donkit_sim::mcap_out::{write_scene, McapOptions};
use donkit_views::sheet::{contact_sheet, Rgb8};
use std::path::Path;

/// The default scene list: `sequences` orbit scenes, one stills scene with
/// `stills` configurations, the three invariance scenes, two novel-object
/// scenes and a held-out scene.
#[must_use]
pub fn scenes_from_counts(sequences: u32, frames: u32, stills: u32) -> Vec<SceneSpec> {
    default_scenes(sequences, frames, stills)
}

/// Parse a compression name.
pub fn parse_compression(s: &str) -> anyhow::Result<Option<mcap::Compression>> {
    match s {
        "zstd" => Ok(Some(mcap::Compression::Zstd)),
        "lz4" => Ok(Some(mcap::Compression::Lz4)),
        "none" => Ok(None),
        _ => anyhow::bail!("unknown compression `{s}` (expected zstd, lz4 or none)"),
    }
}

/// Write every scene as `<out>/<scene>.mcap`; returns (scene, messages, bytes).
pub fn write_all(
    settings: &CellSettings,
    scenes: &[SceneSpec],
    out: &Path,
    opts: McapOptions,
) -> anyhow::Result<Vec<(String, u64, u64)>> {
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let mut rows = Vec::new();
    for spec in scenes {
        let sim = SimScene::new(settings, spec);
        let path = out.join(format!("{}.mcap", spec.id));
        let s = write_scene(&sim, &path, opts)?;
        rows.push((spec.id.to_string(), s.messages.values().sum(), s.bytes));
    }
    Ok(rows)
}

/// A contact sheet: `per_scene` wrist frames of each sequence scene and
/// `per_scene` stills, plus a depth rendering of the first frame.
#[must_use]
pub fn sheet(settings: &CellSettings, scenes: &[SceneSpec], per_scene: u32) -> Rgb8 {
    let mut tiles = Vec::new();
    for spec in scenes {
        let sim = SimScene::new(settings, spec);
        let n = sim.frame_count().max(1);
        for j in 0..per_scene {
            let i = (j * (n - 1)) / per_scene.saturating_sub(1).max(1);
            let t = sim.truth(i.min(n - 1));
            tiles.push(Rgb8 { width: t.frame.width, height: t.frame.height, data: t.frame.rgb.clone() });
            if j == 0 {
                tiles.push(depth_to_rgb(&t.frame));
            }
        }
    }
    contact_sheet(&tiles, per_scene + 1, 240, 4)
}

/// Depth as a picture: near is bright, no return is dark red.
#[must_use]
pub fn depth_to_rgb(f: &donkit_sim::render::RenderedFrame) -> Rgb8 {
    let finite: Vec<f64> = f.depth_m.iter().copied().filter(|z| z.is_finite()).collect();
    let lo = finite.iter().copied().fold(f64::INFINITY, f64::min);
    let hi = finite.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    let mut data = Vec::with_capacity(f.depth_m.len() * 3);
    for &z in &f.depth_m {
        if z.is_finite() {
            #[allow(clippy::cast_possible_truncation, clippy::cast_sign_loss, reason = "a grey level in [0, 255]")]
            let g = (255.0 * (1.0 - (z - lo) / (hi - lo).max(1e-9))) as u8;
            data.extend_from_slice(&[g, g, g]);
        } else {
            data.extend_from_slice(&[90, 0, 0]);
        }
    }
    Rgb8 { width: f.width, height: f.height, data }
}

/// Save an rgb8 picture as PNG.
pub fn save_png(img: &Rgb8, path: &Path) -> anyhow::Result<()> {
    let png = donkit_sim::cell::encode_png_rgb8(img.width, img.height, &img.data);
    std::fs::write(path, png).with_context(|| format!("writing {}", path.display()))
}

/// Send a control request to recorder `name` under `prefix` and return its
/// reply; retries for up to 20 s while the recorder is not reachable.
pub fn control(
    session: &zenoh::Session,
    prefix: &str,
    name: &str,
    body: &serde_json::Value,
) -> anyhow::Result<serde_json::Value> {
    use zenoh::Wait;
    let key = donkit_schemas::topics::recorder_control_key(prefix, name);
    let t0 = std::time::Instant::now();
    loop {
        let replies = session
            .get(&key)
            .payload(body.to_string())
            .timeout(std::time::Duration::from_secs(2))
            .wait()
            .map_err(|e| anyhow::anyhow!("zenoh get {key}: {e}"))?;
        if let Ok(r) = replies.recv() {
            let s = r.result().map_err(|e| anyhow::anyhow!("error reply from {key}: {e:?}"))?;
            let v: serde_json::Value = serde_json::from_slice(&s.payload().to_bytes())?;
            anyhow::ensure!(v["ok"] == true, "recorder refused {body}: {v}");
            return Ok(v);
        }
        anyhow::ensure!(t0.elapsed() < std::time::Duration::from_secs(20), "no recorder answers on {key}");
    }
}

/// The ROS 2 styles on the command line (`--ros2 rmw-zenoh|bridge`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Ros2Arg {
    /// rmw_zenoh keys, attachments and liveliness tokens.
    RmwZenoh,
    /// zenoh-bridge-ros2dds keys and tokens.
    Bridge,
}

impl From<Ros2Arg> for donkit_recorder::ros2::Ros2Style {
    fn from(a: Ros2Arg) -> Self {
        match a {
            Ros2Arg::RmwZenoh => Self::RmwZenoh,
            Ros2Arg::Bridge => Self::Bridge,
        }
    }
}

/// `--clock-offset-ms` as nanoseconds.
pub fn clock_offset_ns(ms: f64) -> anyhow::Result<i64> {
    anyhow::ensure!(ms.is_finite() && ms.abs() <= 10_000.0, "--clock-offset-ms {ms}: a finite offset of at most 10 s");
    #[allow(clippy::cast_possible_truncation, reason = "bounded above")]
    Ok((ms * 1e6).round() as i64)
}

/// `--exposure-ms` checked (motion blur of the wrist camera).
pub fn exposure_ms(ms: f64) -> anyhow::Result<f64> {
    anyhow::ensure!(ms.is_finite() && (0.0..=200.0).contains(&ms), "--exposure-ms {ms}: from 0 to 200 ms");
    Ok(ms)
}

/// `--hand-eye-error MM,DEG` as the fault's pose.
pub fn hand_eye_error(s: &str) -> anyhow::Result<donkit_schemas::geom::Pose> {
    let (mm, deg) = s.split_once(',').with_context(|| format!("--hand-eye-error `{s}`: expected MM,DEG"))?;
    let mm: f64 = mm.trim().parse().with_context(|| format!("--hand-eye-error `{s}`: millimetres"))?;
    let deg: f64 = deg.trim().parse().with_context(|| format!("--hand-eye-error `{s}`: degrees"))?;
    anyhow::ensure!(
        mm.is_finite() && deg.is_finite() && mm.abs() < 100.0 && deg.abs() < 30.0,
        "--hand-eye-error `{s}`: out of range"
    );
    Ok(donkit_sim::cell::hand_eye_error(mm, deg))
}

/// The injected faults of the simulated cell, the same flags on `simcell`
/// and `donkit-demo`.
#[derive(clap::Args, Clone, Debug)]
pub struct FaultArgs {
    /// Depth noise: Gaussian σ = K·Z² metres (0.004 is a D435-class sensor; 0 = exact depth).
    #[arg(long, value_name = "K", default_value_t = 0.0)]
    pub depth_noise: f64,
    /// A camera clock off the robot's: images stamped this much after the instant they show (ms).
    #[arg(long, value_name = "MS", default_value_t = 0.0, allow_hyphen_values = true)]
    pub clock_offset_ms: f64,
    /// A wrong hand-eye calibration on /tf_static: MM,DEG (fixed directions: donkit_sim::cell::hand_eye_error).
    #[arg(long, value_name = "MM,DEG")]
    pub hand_eye_error: Option<String>,
    /// Motion blur: the wrist camera's exposure, ms (its images are the mean over it; 0 = none).
    #[arg(long, value_name = "MS", default_value_t = 0.0)]
    pub exposure_ms: f64,
}

impl FaultArgs {
    /// Set the faults on `settings`, each checked.
    pub fn apply(&self, settings: &mut CellSettings) -> anyhow::Result<()> {
        settings.depth_noise_per_m = self.depth_noise;
        settings.clock_offset_ns = clock_offset_ns(self.clock_offset_ms)?;
        settings.hand_eye_error = self.hand_eye_error.as_deref().map(hand_eye_error).transpose()?;
        settings.exposure_ms = exposure_ms(self.exposure_ms)?;
        Ok(())
    }
}
