//! `recorder`: the capture daemon (issue 3).
fn main() {}
