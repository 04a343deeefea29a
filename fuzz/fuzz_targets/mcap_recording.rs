#![no_main]
libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    swarm::fuzz::mcap_recording(data);
});
