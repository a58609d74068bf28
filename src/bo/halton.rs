//! Scrambled Halton points in the unit cube: the candidate set of the acquisition search.
//! Dimension `i` uses the `i`-th prime as base; each digit position gets its own random
//! permutation of the digits (random digit scrambling), which keeps the low discrepancy
//! while removing the correlations of plain Halton between dimensions. All randomness
//! comes from the caller's RNG.
use rand::seq::SliceRandom;
use rand_chacha::ChaCha8Rng;

use crate::float;

const PRIMES: [u64; 16] = [2, 3, 5, 7, 11, 13, 17, 19, 23, 29, 31, 37, 41, 43, 47, 53];

/// A scrambled Halton sequence of fixed dimension (at most 16).
#[derive(Debug, Clone)]
pub struct ScrambledHalton {
    /// Per dimension: base, and one digit permutation per digit position.
    dims: Vec<(u64, Vec<Vec<u64>>)>,
}

impl ScrambledHalton {
    /// Draws the scrambling for `dim` dimensions (panics above 16: a programming error).
    pub fn new(dim: usize, rng: &mut ChaCha8Rng) -> Self {
        assert!(
            dim <= PRIMES.len(),
            "scrambled Halton supports up to {} dimensions",
            PRIMES.len()
        );
        let dims = PRIMES[..dim]
            .iter()
            .map(|&b| {
                // Enough digits to resolve 2^-53.
                let depth = (53.0 / float::log2(b as f64)).ceil() as usize;
                let perms = (0..depth)
                    .map(|_| {
                        let mut p: Vec<u64> = (0..b).collect();
                        p.shuffle(rng);
                        p
                    })
                    .collect();
                (b, perms)
            })
            .collect();
        ScrambledHalton { dims }
    }

    /// The `index`-th point, in `[0, 1)^dim`.
    pub fn point(&self, index: u64) -> Vec<f64> {
        self.dims
            .iter()
            .map(|(b, perms)| {
                let (mut k, mut v, mut scale) = (index, 0.0, 1.0 / *b as f64);
                for p in perms {
                    v += p[(k % b) as usize] as f64 * scale;
                    k /= b;
                    scale /= *b as f64;
                }
                v.min(1.0 - f64::EPSILON)
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn points_are_stratified_like_a_low_discrepancy_set() {
        let h = ScrambledHalton::new(2, &mut ChaCha8Rng::seed_from_u64(1));
        // 36 = 2^2 * 3^2 points: every cell of the 4 x 9 grid holds exactly one point
        // (the property of Halton points that digit scrambling keeps).
        let mut cells = [[0; 9]; 4];
        for k in 0..36 {
            let p = h.point(k);
            assert!(p.iter().all(|&v| (0.0..1.0).contains(&v)));
            cells[(p[0] * 4.0) as usize][(p[1] * 9.0) as usize] += 1;
        }
        assert!(cells.iter().flatten().all(|&c| c == 1), "{cells:?}");
        // Scrambling changes the points with the seed.
        let h2 = ScrambledHalton::new(2, &mut ChaCha8Rng::seed_from_u64(2));
        assert_ne!(h.point(3), h2.point(3));
    }
}
