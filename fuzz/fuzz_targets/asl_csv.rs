#![no_main]

use topomap_fuzz::readers;

#[global_allocator]
static HEAP: readers::Counting = readers::Counting;

libfuzzer_sys::fuzz_target!(|data: &[u8]| readers::run("asl_csv", data));
