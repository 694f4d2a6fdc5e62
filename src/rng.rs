//! A small deterministic generator (SplitMix64), so that seeded outputs (synthetic data, tests)
//! are identical across platforms and dependency versions.

#[derive(Clone, Debug)]
/// A seeded generator (splitmix64): the same seed gives the same numbers everywhere.
pub struct Rng(u64);

impl Rng {
    /// A generator from `seed`.
    pub fn new(seed: u64) -> Self {
        Rng(seed ^ 0x9E37_79B9_7F4A_7C15)
    }

    /// A test's generator: by default seeded from `name` (the same inputs on every run, so a
    /// failure is not luck of the draw); `RELPOSE_TEST_SEED=fresh` seeds it from the clock
    /// (`.ci/fresh-seeds` sweeps that way), `RELPOSE_TEST_SEED=<u64>` replays a printed seed.
    /// The seed is returned so that a failing run can be repeated.
    pub fn for_test(name: &str) -> (Self, u64) {
        let seed = match std::env::var("RELPOSE_TEST_SEED").as_deref().map(str::trim) {
            Err(_) => name.bytes().fold(0xcbf2_9ce4_8422_2325u64, |h, b| {
                (h ^ b as u64).wrapping_mul(0x0100_0000_01b3)
            }),
            Ok("fresh") => std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)
                .map(|d| d.as_nanos() as u64)
                .unwrap_or(1),
            // A typo must not quietly replay seed 0.
            Ok(s) => s.parse().unwrap_or_else(|_| {
                panic!("RELPOSE_TEST_SEED={s:?} is not a seed (a u64) or `fresh`")
            }),
        };
        (Rng::new(seed), seed)
    }

    /// The generator's whole state, to checkpoint it (`Rng::from_state` resumes it).
    pub fn state(&self) -> u64 {
        self.0
    }

    #[cfg(feature = "train")]
    pub(crate) fn from_state(state: u64) -> Self {
        Rng(state)
    }

    /// The next 64 random bits.
    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    /// Uniform in [0, 1).
    pub fn f64(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
    }

    /// Uniform in [0, 1).
    pub fn f32(&mut self) -> f32 {
        (self.next_u64() >> 40) as f32 * (1.0 / (1u64 << 24) as f32)
    }

    /// Uniform in [lo, hi).
    pub fn range(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * self.f64()
    }

    /// Uniform integer in [0, n); n must be > 0.
    pub fn below(&mut self, n: usize) -> usize {
        (self.f64() * n as f64) as usize % n
    }

    /// Shuffles `v` in place (Fisher-Yates, from the back).
    pub fn shuffle<T>(&mut self, v: &mut [T]) {
        for i in (1..v.len()).rev() {
            v.swap(i, self.below(i + 1));
        }
    }

    /// Moves `k` distinct elements of `v`, drawn uniformly, to its front (a Fisher-Yates shuffle
    /// stopped after `k` steps, from the front); `k` is capped at `v.len()`. Returns that front.
    pub fn pick_distinct<'v, T>(&mut self, v: &'v mut [T], k: usize) -> &'v [T] {
        let k = k.min(v.len());
        for j in 0..k {
            let pick = j + self.below(v.len() - j);
            v.swap(j, pick);
        }
        &v[..k]
    }

    /// Standard normal (Box-Muller).
    pub fn normal(&mut self) -> f64 {
        let u1 = self.f64().max(1e-300);
        let u2 = self.f64();
        (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
    }

    /// A direction uniform on the unit sphere (a normalised standard normal triple).
    pub fn unit_vector(&mut self) -> glam::Vec3 {
        glam::Vec3::new(
            self.normal() as f32,
            self.normal() as f32,
            self.normal() as f32,
        )
        .normalize()
    }

    /// `n` values uniform in [lo, hi).
    pub fn vec_f32(&mut self, n: usize, lo: f32, hi: f32) -> Vec<f32> {
        (0..n).map(|_| lo + (hi - lo) * self.f32()).collect()
    }
}

#[cfg(test)]
mod tests {
    /// The front holds distinct elements, each element as often first as any other.
    #[test]
    fn pick_distinct_draws_distinct_elements_uniformly() {
        let (mut rng, seed) = super::Rng::for_test(concat!(module_path!(), ":", line!()));
        let mut first = [0usize; 5];
        for _ in 0..20_000 {
            let mut v: Vec<usize> = (0..5).collect();
            let front = rng.pick_distinct(&mut v, 3).to_vec();
            assert_eq!(front.len(), 3, "seed {seed}");
            assert!(
                front
                    .iter()
                    .all(|&a| front.iter().filter(|&&b| b == a).count() == 1)
            );
            first[front[0]] += 1;
            let mut all = v.clone();
            all.sort_unstable();
            assert_eq!(
                all,
                (0..5).collect::<Vec<_>>(),
                "seed {seed}: not a permutation"
            );
        }
        for &c in &first {
            assert!(
                (3_500..4_500).contains(&c),
                "seed {seed}: first counts {first:?}"
            );
        }
        let mut short = vec![7, 8];
        assert_eq!(rng.pick_distinct(&mut short, 5).len(), 2, "seed {seed}");
    }
}
