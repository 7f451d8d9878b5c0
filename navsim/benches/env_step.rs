//! Env steps per second on one core (lidar + observation every step), per world.
//!
//! Run: `cargo bench -p navsim --bench env_step` (release build). Prints one line per world.

use std::time::Instant;

use navsim::{Env, Scenario};

/// A cheap deterministic action stream (xorshift), so the RNG costs nothing measurable.
struct Actions(u64);

impl Actions {
    fn next(&mut self) -> [f32; 2] {
        let mut f = || {
            self.0 ^= self.0 << 13;
            self.0 ^= self.0 >> 7;
            self.0 ^= self.0 << 17;
            (self.0 >> 40) as f32 / (1u64 << 23) as f32 - 1.0
        };
        // Mostly forward, so episodes look like driving rather than jitter.
        [0.5 + 0.5 * f(), f()]
    }
}

fn main() {
    let steps: usize = std::env::args()
        .skip(1)
        .find_map(|a| a.parse().ok())
        .unwrap_or(400_000);
    for name in ["static", "dynamic", "unseen"] {
        let s = Scenario::builtin(name).expect("built-in world");
        let mut env = Env::new(&s, 1);
        let mut acts = Actions(0x9E37_79B9_7F4A_7C15);
        let mut checksum = 0.0f64;
        let mut episodes = 0u64;
        // Warm-up.
        for _ in 0..10_000 {
            env.step(acts.next());
        }
        let t0 = Instant::now();
        for _ in 0..steps {
            let out = env.step(acts.next());
            checksum += out.obs[0] as f64;
            if out.terminal || out.truncated {
                env.reset();
                episodes += 1;
            }
        }
        let secs = t0.elapsed().as_secs_f64();
        println!(
            "env_step/{name}: {:.0} steps/s on one core ({steps} steps, {episodes} episodes, {:.2} us/step, checksum {checksum:.1})",
            steps as f64 / secs,
            1e6 * secs / steps as f64
        );
    }
}
