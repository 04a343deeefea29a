#![no_main]
libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    swarm::fuzz::s300_stream(data);
});
