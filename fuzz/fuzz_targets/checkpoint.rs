//! Any bytes as a checkpoint: decoding, checking and building the run it describes must return
//! an error value or a trainer, never panic or allocate without bound.
#![no_main]

use libfuzzer_sys::fuzz_target;
use sbppo::checkpoint;
use sbppo::ppo::{Checkpoint, Trainer};

fuzz_target!(|data: &[u8]| {
    let _ = checkpoint::decode::<Checkpoint>(data).and_then(Trainer::from_checkpoint);
});
