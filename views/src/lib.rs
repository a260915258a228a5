//! Augmented views of a frame, the part of the pipeline that the training
//! side shares: the augmentation sampler with torchvision's semantics and
//! the composed `view_from_orig` with per-stage validity ([`aug`], on the
//! 3×3 matrices of [`geom`]), the per-pair ChaCha12 generator ([`rng`]),
//! the view renderer ([`render`]: shared pyramid, one warp, colour jitter)
//! and the PNG encoder of frames and views ([`png`]), geometric pairs
//! carried through two views ([`geoaug`]), and rgb8 pictures and contact
//! sheets ([`sheet`]).
//!
//! `donkit-preprocess` renders the stored views with it, the Python package
//! renders fresh ones, and the dataset tools check and draw them: the same
//! code, so the same bytes. It depends only on `donkit-format` (for the
//! settings and tables it reads) and pure computation crates: never on the
//! batch pipeline, mcap, the simulator or any network stack (checked by
//! `cargo tree` in `.ci/invariants`).
//!
//! ```
//! use donkit_views::aug::{sample_pair, AugSettings};
//! use donkit_views::rng::PairRng;
//!
//! // One pair of views of a 640x480 frame with 256 correspondences.
//! let mut rng = PairRng::new(7, "scene-a", &[0u8; 32], 0);
//! let pair = sample_pair(&mut rng, &AugSettings::default(), 640, 480, 256, 3);
//! assert_eq!(pair.corr.rows.len(), 256);
//! let m = pair.geom2.view_from_orig_idx(); // 3x3, idx convention
//! assert!((m[2][2] - 1.0).abs() < 1e-12);
//! ```

#![allow(
    clippy::cast_precision_loss,
    clippy::cast_possible_truncation,
    clippy::cast_sign_loss,
    clippy::cast_possible_wrap,
    clippy::cast_lossless,
    reason = "pixel indices, sample coordinates and matrix entries convert between integer and float types within image bounds throughout this crate"
)]

pub mod aug;
pub mod geoaug;
pub mod geom;
pub mod png;
pub mod render;
pub mod rng;
pub mod sheet;
