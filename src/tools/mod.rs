//! The tools room: commands that measure the product rather than serve it. They stand on
//! the service's solve use case and render entry point and on the pipeline; nothing in
//! service, storage or pipeline depends on them. Each tool is a clap `Args` struct and a
//! `run(args)` function, listed once in `main.rs`.

pub mod bench;
pub mod converge;
pub mod plot;
pub mod validate;
