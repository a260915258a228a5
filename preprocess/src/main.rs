//! `preprocess`: recordings to training data (issue 4).
fn main() {}
