//! A recording file, whichever container holds it: MCAP (ours, rosbag2's
//! `mcap` storage) or a ROS 1 bag (`.bag`: librealsense, `rosbag record`).
//! Both give the same [`ChannelInfo`]s and [`Msg`]s with the same
//! locations (chunk offset, ordinal), one chunk in memory at a time, so
//! every pass of the pipeline reads either through this one type.

use crate::bag1::BagFile;
use crate::error::InputError;
use crate::mcapread::{ChannelInfo, McapFile, Msg};
use crate::source::Source;
use std::collections::{BTreeMap, HashMap};
use std::path::Path;

/// The file extension of ROS 1 bags.
pub const BAG_EXTENSION: &str = "bag";

/// An open recording.
pub enum Recording {
    /// An MCAP file.
    Mcap(McapFile),
    /// A ROS 1 bag.
    Bag(BagFile),
}

impl Recording {
    /// Open `path`: a ROS 1 bag when it starts with `#ROSBAG`, else MCAP
    /// (whose reader names what is wrong with anything else).
    pub fn open(path: &Path) -> Result<Self, InputError> {
        let (src, len) = Source::open(path)?;
        let mut head = [0u8; 7];
        let is_bag = len >= 7 && src.read_exact_at(path, 0, &mut head).is_ok() && &head == b"#ROSBAG";
        if is_bag || path.extension().is_some_and(|e| e == BAG_EXTENSION) {
            Ok(Self::Bag(BagFile::from_source(path, src, len)?))
        } else {
            Ok(Self::Mcap(McapFile::from_source(path, src, len)?))
        }
    }

    /// Channels by id.
    #[must_use]
    pub fn channels(&self) -> &HashMap<u16, ChannelInfo> {
        match self {
            Self::Mcap(f) => &f.channels,
            Self::Bag(f) => &f.channels,
        }
    }

    /// The MCAP metadata record `name` (a ROS 1 bag has none).
    #[must_use]
    pub fn metadata(&self, name: &str) -> Option<&BTreeMap<String, String>> {
        match self {
            Self::Mcap(f) => f.metadata.get(name),
            Self::Bag(_) => None,
        }
    }

    /// Visit every message in file order.
    pub fn for_each_message(
        &mut self,
        each: impl FnMut(&ChannelInfo, Msg) -> Result<(), InputError>,
    ) -> Result<(), InputError> {
        match self {
            Self::Mcap(f) => f.for_each_message(each),
            Self::Bag(f) => f.for_each_message(each),
        }
    }

    /// Visit the messages at (chunk offset, ordinal) that `keep` accepts.
    pub fn for_each_message_where(
        &mut self,
        keep: &dyn Fn(u64, u32) -> bool,
        each: impl FnMut(&ChannelInfo, Msg) -> Result<(), InputError>,
    ) -> Result<(), InputError> {
        match self {
            Self::Mcap(f) => f.for_each_message_where(keep, each),
            Self::Bag(f) => f.for_each_message_where(keep, each),
        }
    }

    /// Messages at the given (chunk offset, ordinal) locations, in the order asked.
    pub fn fetch(&mut self, wanted: &[(u64, u32)]) -> Result<Vec<Msg>, InputError> {
        match self {
            Self::Mcap(f) => f.fetch(wanted),
            Self::Bag(f) => f.fetch(wanted),
        }
    }
}
