//! Fuzzes the JSON scene reader; accepted scenes must also survive the round trip.
#![no_main]

use libfuzzer_sys::fuzz_target;
use photonstore::scene::json;

fuzz_target!(|data: &[u8]| {
    if let Ok(loaded) = json::read_bytes("fuzz.json", data) {
        let text = json::to_string(&loaded.scene);
        let again = json::read_bytes("again.json", text.as_bytes()).expect("round trip reads");
        assert_eq!(again.scene, loaded.scene);
    }
});
