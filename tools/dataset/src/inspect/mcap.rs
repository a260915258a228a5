//! The inspection MCAP: Foxglove protobuf channels (schemas with their
//! FileDescriptorSets from `donkit_schemas::msg`, as in the simulator's
//! writer), chunked with zstd, a summary and an `inspect` metadata record
//! naming the dataset, the scene and the manifest's blake3.
//!
//! Per step, for every picture prefix `P` (`/<camera>/color`,
//! `/inspect/view1`, `/inspect/view2`, `/inspect/pair`, `/inspect/geometric/a`, …):
//! `P/image` (`foxglove.CompressedImage`) and `P/annotations`
//! (`foxglove.ImageAnnotations`), stamped with the step's time, plus
//! `/inspect/info` (JSON) describing the step.

use super::draw::{point_color, Shown};
use super::options::{InspectError, InspectOptions};
use super::steps::StepPictures;
use donkit_format::manifest::{Manifest, SceneEntry};
use donkit_schemas::msg::{self, CompressedImage, ImageAnnotations, MessageKind, MCAP_JSON, MCAP_PROTOBUF};
use foxglove::messages::{points_annotation, Color, KeyValuePair, Point2, PointsAnnotation};
use std::collections::{BTreeMap, HashMap};
use std::io::{BufWriter, Seek, Write};
use std::path::Path;

/// Point size of the annotations, px.
pub const POINT_SIZE_PX: f64 = 5.0;

struct Writer<W: Write + Seek> {
    w: ::mcap::Writer<W>,
    schemas: HashMap<&'static str, u16>,
    channels: HashMap<String, (u16, u32)>,
    messages: u64,
}

impl<W: Write + Seek> Writer<W> {
    fn channel(&mut self, topic: &str, kind: Option<MessageKind>) -> ::mcap::McapResult<u16> {
        if let Some((id, _)) = self.channels.get(topic) {
            return Ok(*id);
        }
        let (schema_id, enc) = match kind {
            Some(k) => {
                let id = if let Some(id) = self.schemas.get(k.schema_name()) {
                    *id
                } else {
                    let s = k.schema();
                    let id = self.w.add_schema(s.name, s.encoding, &s.data)?;
                    self.schemas.insert(s.name, id);
                    id
                };
                (id, MCAP_PROTOBUF)
            }
            None => (0, MCAP_JSON),
        };
        let id = self.w.add_channel(schema_id, topic, enc, &BTreeMap::new())?;
        self.channels.insert(topic.to_owned(), (id, 0));
        Ok(id)
    }

    fn write(&mut self, topic: &str, kind: Option<MessageKind>, t_ns: u64, data: &[u8]) -> ::mcap::McapResult<()> {
        let channel_id = self.channel(topic, kind)?;
        let e = self.channels.get_mut(topic).expect("channel just added");
        let sequence = e.1;
        e.1 += 1;
        self.w.write_to_known_channel(
            &::mcap::records::MessageHeader { channel_id, sequence, log_time: t_ns, publish_time: t_ns },
            data,
        )?;
        self.messages += 1;
        Ok(())
    }
}

fn color(c: [u8; 3]) -> Color {
    Color { r: f64::from(c[0]) / 255.0, g: f64::from(c[1]) / 255.0, b: f64::from(c[2]) / 255.0, a: 1.0 }
}

/// An idx point as a Foxglove annotation point (origin at the pixel corner).
#[must_use]
pub fn annotation_point(p: [f64; 2], x_off: f64) -> Point2 {
    Point2 { x: p[0] + 0.5 + x_off, y: p[1] + 0.5 }
}

fn kv(key: &str, value: &impl ToString) -> KeyValuePair {
    KeyValuePair { key: key.to_owned(), value: value.to_string() }
}

fn points(t_ns: u64, pts: &[(usize, [f64; 2])], x_off: f64) -> PointsAnnotation {
    PointsAnnotation {
        timestamp: Some(donkit_schemas::timestamp_from_ns(t_ns)),
        r#type: points_annotation::Type::Points as i32,
        points: pts.iter().map(|(_, p)| annotation_point(*p, x_off)).collect(),
        outline_color: Some(color([255, 255, 255])),
        outline_colors: pts.iter().map(|(i, _)| color(point_color(*i))).collect(),
        fill_color: None,
        thickness: POINT_SIZE_PX,
        metadata: Vec::new(),
    }
}

fn image(t_ns: u64, frame_id: &str, s: &Shown) -> Vec<u8> {
    msg::encode(&CompressedImage {
        timestamp: Some(donkit_schemas::timestamp_from_ns(t_ns)),
        frame_id: frame_id.to_owned(),
        data: s.encoded.clone().into(),
        format: s.format.to_owned(),
    })
}

/// Write the inspection MCAP; returns the number of messages.
pub(super) fn write(
    path: &Path,
    manifest: &Manifest,
    scene: &SceneEntry,
    steps: &[StepPictures],
    opts: &InspectOptions,
    manifest_bytes: &[u8],
) -> Result<u64, InspectError> {
    let io = |source| InspectError::Io { path: path.to_owned(), source };
    let mc = |source| InspectError::Mcap { path: path.to_owned(), source };
    let file = std::fs::File::create(path).map_err(io)?;
    let w = ::mcap::WriteOptions::new()
        .compression(Some(::mcap::Compression::Zstd))
        .chunk_size(Some(4 << 20))
        .profile("")
        .library(concat!("donkit-cell-tools inspect ", env!("CARGO_PKG_VERSION")))
        .create(BufWriter::new(file))
        .map_err(mc)?;
    let mut w = Writer { w, schemas: HashMap::new(), channels: HashMap::new(), messages: 0 };
    let mut meta = BTreeMap::new();
    meta.insert("dataset".to_owned(), opts.dataset.display().to_string());
    meta.insert("scene".to_owned(), scene.id.clone());
    meta.insert("manifest_blake3".to_owned(), blake3::hash(manifest_bytes).to_hex().to_string());
    meta.insert("format_version".to_owned(), manifest.format_version.to_string());
    meta.insert("pairs_per_frame".to_owned(), manifest.pairs_per_frame.to_string());
    meta.insert("points".to_owned(), opts.points.to_string());
    meta.insert("lines".to_owned(), opts.lines.to_string());
    meta.insert(
        "coordinates".to_owned(),
        "annotation = stored idx coordinate + 0.5 (Foxglove: pixel-corner origin)".into(),
    );
    w.w.write_metadata(&::mcap::records::Metadata { name: "inspect".into(), metadata: meta }).map_err(mc)?;
    for s in steps {
        let t = s.step.time_ns;
        let info = serde_json::to_vec(&s.step).expect("JSON");
        w.write("/inspect/info", None, t, &info).map_err(mc)?;
        let common = |source: &str| {
            vec![
                kv("kind", &s.step.kind),
                kv("keys", &s.step.keys.join(",")),
                kv("index", &s.step.index),
                kv("source", &source),
            ]
        };
        for (k, (prefix, frame_id, shown)) in s.singles.iter().enumerate() {
            w.write(&format!("{prefix}/image"), Some(MessageKind::CompressedImage), t, &image(t, frame_id, shown))
                .map_err(mc)?;
            let columns = match (s.step.kind.as_str(), k) {
                ("pair", 0) => "corr.npy[:, 4:6] (u, v)",
                ("pair", 1) => "corr.npy[:, 0:2] (u', v')",
                ("pair", _) => "corr.npy[:, 2:4] (u'', v'')",
                (_, 0) => "uv_a",
                _ => "uv_b",
            };
            let ann = ImageAnnotations {
                timestamp: Some(donkit_schemas::timestamp_from_ns(t)),
                circles: Vec::new(),
                points: vec![points(t, &shown.points, 0.0)],
                texts: Vec::new(),
                metadata: common(columns),
            };
            w.write(&format!("{prefix}/annotations"), Some(MessageKind::ImageAnnotations), t, &msg::encode(&ann))
                .map_err(mc)?;
        }
        // The linked pair side by side, with lines.
        let [ia, ib] = s.linked.1;
        let (a, b) = (&s.singles[ia].2, &s.singles[ib].2);
        let both = super::draw::side_by_side(&a.image, &b.image);
        let shown = Shown { image: both, encoded: Vec::new(), format: "png", points: Vec::new() };
        let enc = super::draw::png(&shown.image, false);
        let shown = Shown { encoded: enc, ..shown };
        let prefix = &s.linked.0;
        w.write(&format!("{prefix}/image"), Some(MessageKind::CompressedImage), t, &image(t, &s.frame_id, &shown))
            .map_err(mc)?;
        let off = f64::from(a.image.width);
        let mut lines = PointsAnnotation {
            timestamp: Some(donkit_schemas::timestamp_from_ns(t)),
            r#type: points_annotation::Type::LineList as i32,
            points: Vec::with_capacity(s.lines.len() * 2),
            outline_color: Some(color([255, 255, 255])),
            outline_colors: Vec::with_capacity(s.lines.len()),
            fill_color: None,
            thickness: 1.0,
            metadata: Vec::new(),
        };
        for &(i, p, q) in &s.lines {
            lines.points.push(annotation_point(p, 0.0));
            lines.points.push(annotation_point(q, off));
            lines.outline_colors.push(color(point_color(i)));
        }
        let ann = ImageAnnotations {
            timestamp: Some(donkit_schemas::timestamp_from_ns(t)),
            circles: Vec::new(),
            points: vec![points(t, &a.points, 0.0), points(t, &b.points, off), lines],
            texts: Vec::new(),
            metadata: common("left | right side by side; lines link the first rows"),
        };
        w.write(&format!("{prefix}/annotations"), Some(MessageKind::ImageAnnotations), t, &msg::encode(&ann))
            .map_err(mc)?;
    }
    let n = w.messages;
    w.w.finish().map_err(mc)?;
    let buf = w.w.into_inner();
    let f = buf.into_inner().map_err(|e| io(e.into_error()))?;
    f.sync_all().map_err(io)?;
    Ok(n)
}
