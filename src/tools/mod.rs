//! Command-line tools that study the pipeline rather than run it: each a clap `Args` struct
//! and a `run` function, so that `main.rs` needs one variant and one dispatch line.

pub mod validate;
