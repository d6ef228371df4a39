//! Fuzzes the CAN configuration: any text either fails to parse, fails validation with a
//! named field, or yields a configuration whose decoder and kernel filters build.

#![no_main]

use drivers::can::{CanConfig, FrameDecoder};
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let Ok(text) = std::str::from_utf8(data) else { return };
    let Ok(config) = toml::from_str::<CanConfig>(text) else { return };
    match FrameDecoder::from_config(&config) {
        Ok(d) => assert_eq!(d.kernel_filters().is_empty(), config.joints.is_empty()),
        Err(e) => assert!(!e.field.is_empty() && !e.reason.is_empty()),
    }
});
