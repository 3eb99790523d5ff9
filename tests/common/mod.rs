//! Engines for the tests. GPU tests take the adapter the environment names
//! (WGPU_BACKEND / WGPU_ADAPTER_NAME, as the CLI does) and fail, never skip,
//! when there is none: CI installs lavapipe so that every kernel runs.
#![allow(dead_code)]

pub mod bin;
pub mod dims;

use gridnav::cpu::engine::CpuEngine;
use gridnav::engine::recording::Engine;
use gridnav::gpu::adapter::{self, AdapterRequest, BackendChoice};
use gridnav::gpu::GpuEngine;

/// `Engine` methods a test's wrapping engine passes to its `inner` engine
/// as they are: `describe`, `max_storage_bytes`, or `profiling` (both
/// profiling methods).
#[macro_export]
macro_rules! pass_to_inner {
    (describe) => {
        fn describe(&self) -> String {
            self.inner.describe()
        }
    };
    (max_storage_bytes) => {
        fn max_storage_bytes(&self) -> u64 {
            self.inner.max_storage_bytes()
        }
    };
    (profiling) => {
        fn set_profiling(&mut self, on: bool) {
            self.inner.set_profiling(on)
        }
        fn take_profile(&mut self) -> gridnav::engine::recording::Profile {
            self.inner.take_profile()
        }
    };
}

pub fn cpu() -> Box<dyn Engine> {
    Box::new(CpuEngine::new())
}

pub fn gpu() -> Box<dyn Engine> {
    Box::new(gpu_engine())
}

pub fn gpu_engine() -> GpuEngine {
    let req = AdapterRequest::from_flags_and_env(None, None, None).expect("adapter request");
    let req = if req.backend == BackendChoice::Cpu {
        AdapterRequest {
            backend: BackendChoice::Auto,
            ..req
        }
    } else {
        req
    };
    let a = adapter::select(&req)
        .expect("adapter selection")
        .expect("GPU tests need a wgpu adapter: install Mesa's lavapipe (apt-get install mesa-vulkan-drivers libvulkan1)");
    let (device, queue) = adapter::open_device(&a.adapter).expect("device");
    GpuEngine::new(device, queue, a.info.name)
}

/// The default config with the paper's 8-8 networks, then `base` and then
/// `extra` overrides (`section.key=value`). The tests' small configs keep
/// 8-8: the default's 32-32 networks cost lavapipe about 10x per update and
/// test nothing these tests are about (tests/learning_quality.rs trains the
/// default itself, tests/portability.rs builds it for every backend).
pub fn config_with(base: &[&str], extra: &[&str]) -> gridnav::config::Checked {
    let all: Vec<String> = ["agent.hidden=[8, 8]"]
        .iter()
        .chain(base)
        .chain(extra)
        .map(|s| s.to_string())
        .collect();
    gridnav::config::Config::default()
        .with_overrides(&all)
        .unwrap()
}

/// |a - b| <= tol * max(1, |a|, |b|): relative for large values, absolute near zero.
pub fn close(a: f32, b: f32, tol: f32) -> bool {
    (a - b).abs() <= tol * 1f32.max(a.abs()).max(b.abs())
}

pub fn assert_close(what: &str, a: &[f32], b: &[f32], tol: f32) {
    assert_eq!(a.len(), b.len(), "{what}: lengths");
    let mut worst = (0usize, 0.0f32);
    for i in 0..a.len() {
        let err = (a[i] - b[i]).abs() / 1f32.max(a[i].abs()).max(b[i].abs());
        if err > worst.1 || err.is_nan() {
            worst = (i, err);
        }
    }
    assert!(
        worst.1 <= tol,
        "{what}: element {} differs: {} vs {} (relative error {}, tolerance {tol})",
        worst.0,
        a[worst.0],
        b[worst.0],
        worst.1
    );
}

/// A small deterministic stream for test data.
pub struct TestRng(u64);

impl TestRng {
    pub fn new(seed: u64) -> Self {
        TestRng(
            seed.wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407),
        )
    }
    pub fn next_u32(&mut self) -> u32 {
        self.0 = self
            .0
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        (self.0 >> 33) as u32
    }
    pub fn unit(&mut self) -> f32 {
        (self.next_u32() >> 7) as f32 / (1u32 << 24) as f32
    }
    pub fn range(&mut self, lo: f32, hi: f32) -> f32 {
        lo + (hi - lo) * self.unit()
    }
    pub fn below(&mut self, n: u32) -> u32 {
        self.next_u32() % n
    }
}
