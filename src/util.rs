//! Small helpers every layer uses: a panic payload as text, and the seed mixing that makes the
//! searches' and the trainer's sampling independent of threads and batching.

/// Turns a panic payload into a message.
pub(crate) fn panic_message(payload: &(dyn std::any::Any + Send)) -> String {
    if let Some(s) = payload.downcast_ref::<&str>() {
        (*s).to_string()
    } else if let Some(s) = payload.downcast_ref::<String>() {
        s.clone()
    } else {
        "non-string panic payload".to_string()
    }
}

/// Mixes a seed with a counter into a new seed (splitmix64): the searches' per-node sampling
/// seeds, and the trainer's per-round instance seeds.
pub fn mix_seed(seed: u64, n: u64) -> u64 {
    splitmix_finalise(
        seed ^ n
            .wrapping_mul(0x9E37_79B9_7F4A_7C15)
            .wrapping_add(0x632B_E59B_D9B4_E019),
    )
}

/// SplitMix64's finaliser: a bijection of `u64` that spreads every input bit over the output.
pub fn splitmix_finalise(mut z: u64) -> u64 {
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}
