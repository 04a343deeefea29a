#![no_main]
libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    swarm::fuzz::scenario_toml(data);
});
