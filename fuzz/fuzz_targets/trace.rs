//! Any bytes as a trace file: parsing and replaying must return an error value or a report,
//! never panic or allocate without bound.
#![no_main]

use libfuzzer_sys::fuzz_target;
use sbppo::trace::Trace;

fuzz_target!(|data: &[u8]| {
    let _ = Trace::from_csv(data).and_then(|t| t.replay());
});
