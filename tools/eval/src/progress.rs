//! The progress of an evaluation, for whoever shows it: the library
//! reports its work through [`Progress`] and draws nothing itself (the
//! `evaluate` binary draws a bar on stderr; [`NoProgress`] reports nowhere).

use crate::data::MatchTable;
use crate::options::Source;

/// Where an evaluation reports its progress ([`evaluate_with`](crate::evaluate_with)).
///
/// An evaluation calls [`start`](Self::start) once, before its first
/// table, with the work of the whole run; then [`step`](Self::step) as
/// units of it are done, adding up to that length; then
/// [`finish`](Self::finish) when it succeeds (not when it fails). The unit
/// of work is, for descriptor sources ([`Source::Descriptors`],
/// [`Source::Patch`]), a distinct B frame of a table (each searched once
/// for all its pairs' keypoints, the bulk of the time), otherwise a table.
/// A comparison ([`sets::compare_with`](crate::sets::compare_with)) runs one
/// evaluation per set and source, so `start` comes again after `finish`.
///
/// The calls come one at a time, never from inside a parallel section; the
/// trait asks for `Sync` so that an evaluation run in a rayon pool
/// (`pool.install(|| evaluate_with(&opts, &progress))`) can be handed one.
pub trait Progress: Sync {
    /// The run has `len` units of `what` to go through: `"B frames"` for
    /// descriptor sources, `"tables"` otherwise.
    fn start(&self, len: u64, what: &'static str);
    /// `n` more units are done.
    fn step(&self, n: u64);
    /// The run is done.
    fn finish(&self) {}
}

/// Reports nowhere: the progress of [`evaluate`](crate::evaluate) and
/// [`sets::compare`](crate::sets::compare).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct NoProgress;

impl Progress for NoProgress {
    fn start(&self, _len: u64, _what: &'static str) {}

    fn step(&self, _n: u64) {}
}

/// The work of one table, the unit of [`Progress`]: for descriptor
/// sources its distinct B frames (each searched once for all its pairs'
/// keypoints, the bulk of the time; reading the A frames' descriptors at
/// the keypoints first is a small part), otherwise the table itself.
pub(crate) fn work_of(source: &Source, t: &MatchTable) -> u64 {
    match source {
        Source::Descriptors(_) | Source::Patch(_) => {
            t.frame_b.iter().collect::<std::collections::BTreeSet<_>>().len() as u64
        }
        _ => 1,
    }
}
