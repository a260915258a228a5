//! Progress bars on stderr (hidden with `--quiet` or when disabled).

/// A bar of `len` steps labelled `msg`, or a hidden one.
#[must_use]
pub fn progress(enabled: bool, len: u64, msg: &str) -> indicatif::ProgressBar {
    if !enabled {
        return indicatif::ProgressBar::hidden();
    }
    let pb = indicatif::ProgressBar::new(len);
    pb.set_style(
        indicatif::ProgressStyle::with_template("{msg:>12} [{bar:40}] {pos}/{len} {per_sec} eta {eta}")
            .expect("template")
            .progress_chars("=> "),
    );
    pb.set_message(msg.to_owned());
    pb
}
