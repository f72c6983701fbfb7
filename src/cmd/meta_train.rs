//! `pcm meta-train`: MAML meta-training of the reaching policy (SPEC §7).
//!
//! Writes into `--out DIR`: `policy.safetensors` + `policy.json` (the checkpoint, rewritten
//! atomically every `checkpoint_every` iterations and at the end), and one MCAP log per run
//! segment, `train-NNNNN.mcap` (NNNNN = first iteration of the segment), with `/train/metrics`.

use anyhow::{bail, Context};
use pcm_env::DynamicsSource;
use pcm_maml::checkpoint::WEIGHTS_FILE;
use pcm_maml::{run_training, IterationMetrics, MamlConfig, MamlError, Trainer};
use pcm_twin::TwinConfig;
use std::path::{Path, PathBuf};

/// Arguments of `pcm meta-train`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Dynamics to train on: `twin`, `twin:PLANT.toml` (a plant: a TOML file of the twin's
    /// fields, e.g. arms/stiff.toml), or the directory of a trained LSTM surrogate.
    #[arg(long, default_value = "twin")]
    pub dynamics: String,
    /// Output directory for the checkpoint and the MCAP logs.
    #[arg(long)]
    pub out: PathBuf,
    /// Total number of meta-iterations (overrides the config file and the checkpoint).
    #[arg(long)]
    pub iterations: Option<usize>,
    /// Seed of the run (overrides the config file).
    #[arg(long)]
    pub seed: Option<u64>,
    /// Meta-training configuration (TOML; every key optional, see `MamlConfig`).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Continue the run whose checkpoint is in `--out` (its configuration is used).
    #[arg(long)]
    pub resume: bool,
    /// Tasks per meta-batch (overrides the config file).
    #[arg(long)]
    pub meta_batch: Option<usize>,
    /// First-order MAML (drop the second-order terms).
    #[arg(long)]
    pub first_order: bool,
    /// No progress bar; one line per iteration on stderr instead.
    #[arg(long)]
    pub quiet: bool,
}

/// One line describing an iteration.
pub fn describe(m: &IterationMetrics) -> String {
    format!(
        "it {:4}  return pre {:8.3} post {:8.3}  dist {:6.1} → {:6.1} mm  {} kl {:.4} ls {:2} cg {:.1e}  {:.2} s",
        m.iteration,
        m.pre_return,
        m.post_return,
        m.pre_distance_mm,
        m.post_distance_mm,
        if m.step.accepted { "step" } else { "REJECT" },
        m.step.kl,
        m.step.ls_steps,
        m.step.cg_residual,
        m.time_s
    )
}

/// Train `trainer` to the end, logging into `out`, with a progress bar unless `quiet`.
pub fn train_with_progress<B: pcm_core::BatchDynamics>(
    trainer: &mut Trainer<B>,
    out: &Path,
    quiet: bool,
    label: &str,
) -> anyhow::Result<()> {
    let start = trainer.iteration();
    let log_path = out.join(format!("train-{start:05}.mcap"));
    let opts = pcm_log::LoggerOptions::default()
        .with_metadata("command", "meta-train")
        .with_metadata("seed", trainer.config().seed.to_string())
        .with_metadata(
            "config",
            serde_json::to_string(trainer.config()).unwrap_or_default(),
        );
    let mut log = pcm_log::Logger::create(&log_path, opts)
        .with_context(|| format!("cannot create {}", log_path.display()))?;
    let stop = pcm_signal::install().ok();
    let total = trainer.config().iterations as u64;
    let bar = if quiet {
        indicatif::ProgressBar::hidden()
    } else {
        let b = indicatif::ProgressBar::new(total);
        b.set_style(
            indicatif::ProgressStyle::with_template(
                "{prefix} [{elapsed_precise}] {bar:30} {pos}/{len} {msg}",
            )
            .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
        );
        b.set_prefix(label.to_string());
        b.set_position(start as u64);
        b
    };
    let result = run_training(trainer, out, Some(&mut log), stop, |m| {
        if let Some(why) = &m.step.reject_reason {
            let line = format!("iteration {}: outer step rejected: {why}", m.iteration);
            if quiet {
                eprintln!("{line}");
            } else {
                bar.println(line);
            }
        }
        if quiet {
            eprintln!("{}", describe(m));
        } else {
            bar.set_message(format!(
                "post-adapt return {:.3}, dist {:.1} mm",
                m.post_return, m.post_distance_mm
            ));
            bar.inc(1);
        }
    });
    bar.finish_and_clear();
    log.finish().context("finishing the training log")?;
    result?;
    if stop.is_some_and(|s| s.load(std::sync::atomic::Ordering::Relaxed)) {
        eprintln!(
            "interrupted at iteration {}: checkpoint written, continue with --resume",
            trainer.iteration()
        );
    }
    Ok(())
}

/// Run the subcommand.
pub fn run(args: Args) -> anyhow::Result<()> {
    let backend = DynamicsSource::open(&args.dynamics, TwinConfig::default())?;
    let make = |n: usize| -> Result<_, MamlError> { Ok(backend.batch(n)?) };
    let mut trainer = if args.resume {
        if args.config.is_some()
            || args.seed.is_some()
            || args.meta_batch.is_some()
            || args.first_order
        {
            bail!("--resume continues with the checkpoint's configuration: drop --config/--seed/--meta-batch/--first-order");
        }
        Trainer::resume(
            &args.out,
            args.iterations,
            backend.workspace().clone(),
            make,
        )
        .with_context(|| format!("cannot resume from {}", args.out.display()))?
    } else {
        if args.out.join(WEIGHTS_FILE).exists() {
            bail!(
                "{} already holds a checkpoint: pass --resume to continue it, or choose another --out",
                args.out.display()
            );
        }
        let mut cfg: MamlConfig = crate::config::load_or_default(args.config.as_deref())?;
        if let Some(n) = args.iterations {
            cfg.iterations = n;
        }
        if let Some(s) = args.seed {
            cfg.seed = s;
        }
        if let Some(m) = args.meta_batch {
            cfg.meta_batch = m;
        }
        cfg.first_order |= args.first_order;
        std::fs::create_dir_all(&args.out)
            .with_context(|| format!("cannot create {}", args.out.display()))?;
        Trainer::new(cfg, backend.workspace().clone(), make)?
    };
    let t0 = std::time::Instant::now();
    train_with_progress(&mut trainer, &args.out, args.quiet, "meta-train")?;
    println!(
        "meta-trained {} iterations on {} in {:.1} s: policy in {}",
        trainer.iteration(),
        backend.describe(),
        t0.elapsed().as_secs_f64(),
        args.out.join(WEIGHTS_FILE).display()
    );
    Ok(())
}
