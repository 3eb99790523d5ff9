//! The one-off probe behind [`preferred`]: the two inner loops that
//! bound the CPU backend's training, timed at each width this CPU runs, the
//! fastest kept. A 32-32 layer of the gradient's blocked product over a
//! block of 64 samples and of the rollout's dense layer over W envs, a few
//! hundred times each, best of three; about 10 ms in all.

use super::grad::dense;
use super::mlp::dense_relu;
use super::width::{self, LaneFn, Width};
use std::time::{Duration, Instant};

/// The width the CPU backend runs: `GRIDNAV_LANES` (a [`Width::name`]'s
/// first word: `avx512`, `avx2` or `portable`) where set and available,
/// else the fastest of [`Width::available`] by a one-off probe, made once
/// per process. The bits do not depend on the width, so the choice only
/// changes the speed. The probe is needed because the widest is not
/// always the fastest: an AVX-512 unit that runs 512-bit operations as
/// two 256-bit halves gains nothing from 16 lanes.
pub fn preferred() -> Width {
    static CHOICE: std::sync::OnceLock<Width> = std::sync::OnceLock::new();
    *CHOICE.get_or_init(|| {
        let available = Width::available();
        if let Ok(want) = std::env::var("GRIDNAV_LANES") {
            match available.iter().find(|w| w.name().split(' ').next() == Some(&want)) {
                Some(w) => return *w,
                None => {
                    let names: Vec<&str> = available
                        .iter()
                        .filter_map(|w| w.name().split(' ').next())
                        .collect();
                    eprintln!(
                        "gridnav: GRIDNAV_LANES={want} is not a width this CPU runs ({}); measuring the fastest instead",
                        names.join(", ")
                    );
                }
            }
        }
        fastest(&available)
    })
}

/// The fastest of `widths` (the first one on a tie or a single width).
pub(super) fn fastest(widths: &[Width]) -> Width {
    let mut best = (widths[0], Duration::MAX);
    if widths.len() == 1 {
        return best.0;
    }
    for &w in widths {
        let t = (0..3)
            .map(|_| width::run(w, Probe))
            .min()
            .unwrap_or(Duration::MAX);
        if t < best.1 {
            best = (w, t);
        }
    }
    best.0
}

struct Probe;

impl LaneFn for Probe {
    type Out = Duration;
    #[inline(always)]
    fn call<const W: usize>(self) -> Duration {
        const N: usize = 32;
        const ROWS: usize = 64;
        let x: Vec<f32> = (0..(ROWS + 8) * N).map(|i| (i % 7) as f32 * 0.1).collect();
        let wt: Vec<f32> = (0..N * N).map(|i| (i % 5) as f32 * 0.01 - 0.02).collect();
        let b = vec![0.01f32; N];
        let mut y = vec![0.0f32; ROWS * N];
        let xl: Vec<[f32; W]> = (0..N).map(|i| [i as f32 * 0.01; W]).collect();
        let mut yl = vec![[0.0f32; W]; N];
        let start = Instant::now();
        for _ in 0..100 {
            dense::<W>(ROWS, &x, N, &wt, &b, N, true, &mut y);
            for _ in 0..64 / W {
                dense_relu::<W>(&wt, &b, &xl, &mut yl);
            }
            std::hint::black_box((&mut y, &mut yl));
        }
        start.elapsed()
    }
}
