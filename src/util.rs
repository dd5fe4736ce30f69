//! Small helpers every layer uses: a panic payload as text, the seed mixing that makes the
//! searches' and the trainer's sampling independent of threads and batching, and the error of
//! a name that is none of the known ones ([`UnknownName`]).

/// FNV-1a, 64 bits: a hash stable across builds and platforms (the fingerprints of suites,
/// results files and recipe steps that are written to disk and compared later).
#[derive(Clone, Copy, Debug)]
pub struct Fnv1a(u64);

impl Default for Fnv1a {
    fn default() -> Self {
        Fnv1a::new()
    }
}

impl Fnv1a {
    /// The empty hash.
    pub fn new() -> Self {
        Fnv1a(0xcbf2_9ce4_8422_2325)
    }

    /// Adds `bytes`.
    pub fn write(&mut self, bytes: &[u8]) -> &mut Self {
        for &b in bytes {
            self.0 ^= u64::from(b);
            self.0 = self.0.wrapping_mul(0x0100_0000_01b3);
        }
        self
    }

    /// The hash.
    pub fn finish(&self) -> u64 {
        self.0
    }
}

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

/// A name that is none of the known ones: what `FromStr` of the crate's named choices refuses
/// (a domain, an algorithm, a PushT variant, a commit policy, a world, ...). It prints
/// ``unknown {what} `{name}` ({choices})``.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
#[error("unknown {what} `{name}` ({choices})")]
#[non_exhaustive]
pub struct UnknownName {
    /// What was named (`domain`, `algorithm`, `PushT variant`, ...).
    pub what: &'static str,
    /// The name given.
    pub name: String,
    /// The known names, as the message lists them.
    pub choices: &'static str,
}

impl UnknownName {
    /// `name` refused as a `what`, the known names being `choices`.
    pub fn new(what: &'static str, name: &str, choices: &'static str) -> Self {
        UnknownName {
            what,
            name: name.to_string(),
            choices,
        }
    }
}

/// The message, for a front end that reports errors as text (the CLI's `?`).
impl From<UnknownName> for String {
    fn from(e: UnknownName) -> String {
        e.to_string()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_unknown_domain_names_itself_and_the_choices() {
        let e = "chess".parse::<crate::domain::DomainKind>().unwrap_err();
        assert!(matches!(&e, UnknownName { what: "domain", name, .. } if name == "chess"));
        assert_eq!(
            e.to_string(),
            "unknown domain `chess` (toy, panda-shelf, pusht)"
        );
    }
}
