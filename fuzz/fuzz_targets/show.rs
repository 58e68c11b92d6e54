//! Fuzz target: `show` inputs through their real load path ([`aerodm::inputs::drive`]), raw
//! byte mutations and structure-aware ones ([`aerodm_fuzz::mutate`]).
#![no_main]
use libfuzzer_sys::{fuzz_mutator, fuzz_target};

fuzz_target!(|data: &[u8]| {
    let _ = aerodm::inputs::drive(aerodm::inputs::Kind::Show, data);
});

fuzz_mutator!(|data: &mut [u8], size: usize, max_size: usize, seed: u32| {
    aerodm_fuzz::mutate(data, size, max_size, seed)
});
