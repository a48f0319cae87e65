//! Fuzzes the MGF reader: the input is the main file; an include of `inc.mgf` sees the same
//! bytes reversed, so include handling is exercised too. The reader must never panic.
#![no_main]

use libfuzzer_sys::fuzz_target;
use photonstore::scene::mgf::{MemorySource, MgfOptions, read_source};

fuzz_target!(|data: &[u8]| {
    let mut rev = data.to_vec();
    rev.reverse();
    let src = MemorySource::new().with("main.mgf", data).with("inc.mgf", rev);
    let opts = MgfOptions {
        max_surfaces: 10_000,
        ..MgfOptions::default()
    };
    let _ = read_source("main.mgf", &src, &opts);
});
