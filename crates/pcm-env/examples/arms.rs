//! How far each lab arm (`arms/*.toml`, or the plant files given as arguments) is from the
//! default twin: its static tip at a few constant pressures, and how far the default twin's
//! static IK pressures miss on it, over 20 reachable targets of the default task distribution
//! (seed 7): statically (quasi-static tip, centre of the hysteresis loop) and held (the arm at
//! rest, noise off, the IK pressures held for 30 periods: lag and hysteresis included).
//!
//! ```sh
//! cargo run --release -p pcm-env --example arms            # every arms/*.toml
//! cargo run --release -p pcm-env --example arms -- my.toml # given plant files
//! ```

use pcm_core::{Dynamics, Position, Pressures};
use pcm_env::{TaskDistribution, HARDWARE_TASK, PAPER_TASK_1, PAPER_TASK_2};
use pcm_twin::ik::{is_reachable, nearest_reachable, solve_ik, IkOptions, REACH_TOLERANCE_MM};
use pcm_twin::{Twin, TwinConfig};
use std::path::PathBuf;

fn dist(a: &Position, b: &Position) -> f64 {
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y) * (x - y))
        .sum::<f64>()
        .sqrt()
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    let n = v.len();
    if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    }
}

fn held_tip(cfg: &TwinConfig, p: &Pressures) -> Position {
    let mut twin = Twin::new(TwinConfig {
        noise_mm: 0.0,
        ..cfg.clone()
    })
    .expect("validated");
    twin.reset(&[0.0; 6], 0).expect("finite");
    for _ in 0..30 {
        twin.step(p).expect("finite");
    }
    twin.true_tip()
}

fn fmt(p: &Position) -> String {
    let c = |v: f64| if v.abs() < 0.05 { 0.0 } else { v };
    format!("({:.1}, {:.1}, {:.1})", c(p[0]), c(p[1]), c(p[2]))
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut files: Vec<PathBuf> = std::env::args().skip(1).map(PathBuf::from).collect();
    if files.is_empty() {
        let dir = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../arms");
        files = std::fs::read_dir(&dir)?
            .map(|e| e.map(|e| e.path()))
            .collect::<Result<_, _>>()?;
        files.retain(|p| p.extension().is_some_and(|e| e == "toml"));
        files.sort();
    }
    let nominal = TwinConfig::default();
    let tasks = TaskDistribution::default().sample(&nominal, 20, 7)?;
    let ik: Vec<(Position, Pressures)> = tasks
        .iter()
        .map(|t| {
            (
                t.target,
                solve_ik(&nominal, &t.target, &IkOptions::default()).pressures,
            )
        })
        .collect();
    let all100 = [100.0; 6];
    let bend = [300.0, 0.0, 0.0, 300.0, 0.0, 0.0];
    let mut rows = vec![("default twin".to_string(), nominal.clone())];
    for f in &files {
        let name = f.file_name().map_or_else(
            || f.display().to_string(),
            |n| n.to_string_lossy().into_owned(),
        );
        rows.push((name, TwinConfig::load(f)?));
    }
    println!("| arm | static tip, all 100 kPa (mm) | static tip, u11 = u21 = 300 kPa (mm) | nominal IK miss, static: median / max (mm) | held 3 s: median / max (mm) | targets reachable on the arm |");
    println!("|---|---|---|---|---|---|");
    for (name, cfg) in &rows {
        let t100 = cfg.static_tip(&all100);
        let tb = cfg.static_tip(&bend);
        let stat: Vec<f64> = ik
            .iter()
            .map(|(x, p)| dist(&cfg.static_tip(p), x))
            .collect();
        let held: Vec<f64> = ik.iter().map(|(x, p)| dist(&held_tip(cfg, p), x)).collect();
        let reach = ik
            .iter()
            .filter(|(x, _)| is_reachable(cfg, x, REACH_TOLERANCE_MM))
            .count();
        println!(
            "| {name} | {} (Δz {:+.1}) | {} (Δ {:.1}) | {:.1} / {:.1} | {:.1} / {:.1} | {reach}/20 |",
            fmt(&t100),
            t100[2] - nominal.static_tip(&all100)[2],
            fmt(&tb),
            dist(&tb, &nominal.static_tip(&bend)),
            median(stat.clone()),
            stat.iter().cloned().fold(0.0, f64::max),
            median(held.clone()),
            held.iter().cloned().fold(0.0, f64::max),
        );
    }
    println!();
    println!("| arm | paper Task 1 (0, 80, 740) | paper Task 2 (22, −166, 736) | hardware task (40, 80, 740) |");
    println!("|---|---|---|---|");
    for (name, cfg) in &rows {
        let r = |t: &Position| {
            let s = nearest_reachable(cfg, t, REACH_TOLERANCE_MM);
            if s.error_mm <= REACH_TOLERANCE_MM {
                "reachable".to_string()
            } else {
                format!("{:.1} mm short", s.error_mm)
            }
        };
        println!(
            "| {name} | {} | {} | {} |",
            r(&PAPER_TASK_1.target),
            r(&PAPER_TASK_2.target),
            r(&HARDWARE_TASK.target)
        );
    }
    Ok(())
}
