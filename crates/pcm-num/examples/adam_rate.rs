//! Time of one [`pcm_num::Adam::step_team_scaled`] (f32) on a two-member team, at the LSTM
//! surrogate's size (168 600 parameters: each member steps 84 300), and at an eighth of it,
//! where the four streams fit the cores' L2 caches.
//!
//! ```text
//! cargo run --release -p pcm-num --example adam_rate [-- ROUNDS]
//! ```
//!
//! Prints, per size, the median over `ROUNDS` (default 5) rounds of 1 000 steps each: µs per
//! step and ns per parameter per member.

use pcm_num::{Adam, AdamConfig, Team};
use std::time::Instant;

mod common;
use common::{median, rounds_arg};

fn main() {
    let rounds = rounds_arg(5);
    let mut team = Team::new(2);
    for n in [168_600usize, 168_600 / 8] {
        let mut params: Vec<f32> = (0..n).map(|i| (i % 100) as f32 * 0.01).collect();
        let grads: Vec<f32> = (0..n)
            .map(|i| ((i * 31) % 200) as f32 * 0.001 - 0.1)
            .collect();
        let mut opt = Adam::<f32>::new(
            AdamConfig {
                lr: 1e-3,
                beta1: 0.9,
                beta2: 0.999,
                eps: 1e-8,
            },
            n,
        );
        let reps = 1000;
        let times: Vec<f64> = (0..rounds)
            .map(|_| {
                let t = Instant::now();
                for _ in 0..reps {
                    opt.step_team_scaled(&mut team, &mut params, &grads, 1.0)
                        .expect("same lengths");
                }
                t.elapsed().as_secs_f64() / reps as f64
            })
            .collect();
        let t = median(times);
        println!(
            "{n:6} parameters, 2 members: {:.1} us per step, {:.3} ns per parameter per member",
            t * 1e6,
            t * 1e9 / (n as f64 / 2.0)
        );
    }
}
