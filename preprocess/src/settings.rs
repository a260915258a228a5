//! Settings of `preprocess shard`: defined with the dataset format (they
//! all go into the manifest; any change rebuilds what depends on it).

pub use donkit_format::settings::{DepthSettings, Pairs, RegisterDepth, SettingsError, ShardSettings};
pub use donkit_format::FORMAT_VERSION as DATASET_FORMAT_VERSION;
