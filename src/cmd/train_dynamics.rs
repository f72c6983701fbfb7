//! `pcm train-dynamics`: train the LSTM surrogate on a babbling dataset, or evaluate one
//! (SPEC §5).
//!
//! The data is a CSV dataset or a babbling run's MCAP log ([`pcm_data::mcap`] has the
//! rule that turns its `/pcm/command` and `/pcm/position` messages into rows).
//!
//! Training writes `DIR/surrogate.safetensors` (PyTorch names) and `DIR/surrogate.json`
//! (metadata), and logs per-epoch metrics to `/train/metrics` in an MCAP log
//! (`DIR/train-dynamics.mcap` unless `--log`). `--eval DIR` reports one-step RMSE (normalised
//! and mm), R², 10-step open-loop rollouts on the data, and policy-like rollouts against the twin.

use crate::config;
use anyhow::{bail, Context};
use pcm_data::Dataset;
use pcm_log::{Logger, LoggerOptions};
use pcm_surrogate::{
    data::WindowSet, evaluate, policy_like_rollouts, EvalOptions, Metrics, Preset, RolloutMetrics,
    SurrogateModel, TrainConfig, Variant,
};
use pcm_twin::{Twin, TwinConfig};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use std::sync::atomic::Ordering;

/// Arguments of `pcm train-dynamics`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Babbling dataset: the CSV (t,u11,u12,u13,u21,u22,u23,x,y,z) written by `pcm babble` or
    /// `pcm run-hw babble`, or the MCAP log of such a run (each /pcm/command, as applied after
    /// the safety filter, paired with the latest /pcm/position logged at or before it).
    #[arg(long, value_name = "FILE.csv|FILE.mcap")]
    pub data: PathBuf,
    /// For an MCAP log: largest relative deviation of an interval between commands from the
    /// log's median interval (a pause, or a late cycle of the loop that recorded it, would put
    /// windows across a gap) [default: 0.5; `inf` switches the check off].
    #[arg(long, value_name = "D")]
    pub max_dt_deviation: Option<f64>,
    /// For an MCAP log: oldest a row's position may be, in s, counted from the first command
    /// that moved the arm after it (a stale tracker) [default: three median intervals; `inf`
    /// switches the check off].
    #[arg(long, value_name = "S")]
    pub max_position_age_s: Option<f64>,
    /// Output model directory (surrogate.safetensors + surrogate.json); created if missing.
    #[arg(
        long,
        value_name = "DIR",
        required_unless_present = "eval",
        conflicts_with = "eval"
    )]
    pub out: Option<PathBuf>,
    /// Evaluate the model in DIR on --data instead of training.
    #[arg(long, value_name = "DIR")]
    pub eval: Option<PathBuf>,
    /// Input variant: `narx` (pressures and positions, eq. 19) or `pressures` (pressures only).
    #[arg(long, value_name = "VARIANT")]
    pub variant: Option<Variant>,
    /// Training schedule: `default` (pcm's) or `paper` (Adam lr 0.1, ×0.5 every 5 epochs,
    /// batch 32, 30 epochs, RMSE loss).
    #[arg(long, value_name = "PRESET")]
    pub preset: Option<Preset>,
    /// Number of epochs (overrides the preset and the config file).
    #[arg(long, value_name = "N")]
    pub epochs: Option<usize>,
    /// Initial learning rate (overrides the preset and the config file).
    #[arg(long, value_name = "LR", allow_hyphen_values = true)]
    pub lr: Option<f64>,
    /// Seed of the initialisation and the shuffling.
    #[arg(long, value_name = "S")]
    pub seed: Option<u64>,
    /// Worker threads (0 = all cores).
    #[arg(long, value_name = "N")]
    pub threads: Option<usize>,
    /// TOML file: optional `preset = "paper"|"default"`, a `[train]` table with any field of the
    /// training configuration (variant, target, hidden, epochs, batch_size, lr, lr_decay,
    /// lr_decay_every, loss, beta1, beta2, eps, max_grad_norm, train_fraction, seed, threads,
    /// p_max_kpa) and an `[eval]` table (horizon, rollout_stride). Flags override it.
    #[arg(long, value_name = "FILE.toml")]
    pub config: Option<PathBuf>,
    /// MCAP log of the training run [default: DIR/train-dynamics.mcap].
    #[arg(long, value_name = "FILE.mcap")]
    pub log: Option<PathBuf>,
    /// With --eval: write the first N windows' normalised inputs, the raw network outputs and
    /// the predicted positions as JSON to FILE (for checking the weights in PyTorch).
    #[arg(long, value_name = "FILE.json", requires = "eval")]
    pub dump: Option<PathBuf>,
    /// Number of windows in --dump.
    #[arg(long, value_name = "N", default_value_t = 16)]
    pub dump_windows: usize,
    /// Print the summary as JSON.
    #[arg(long)]
    pub json: bool,
}

/// The configuration file of `pcm train-dynamics`.
#[derive(Debug, Default, Clone, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
struct TrainFile {
    preset: Option<Preset>,
    train: Option<toml::Table>,
    eval: EvalOptions,
}

#[derive(Debug, Serialize)]
struct TrainSummary<'a> {
    out: &'a Path,
    log: &'a Path,
    variant: Variant,
    preset: Preset,
    epochs_run: usize,
    train_seconds: f64,
    train: &'a Metrics,
    validation: &'a Metrics,
    policy_like: &'a RolloutMetrics,
}

#[derive(Debug, Serialize)]
struct EvalSummary<'a> {
    model: &'a Path,
    data: &'a Path,
    variant: Variant,
    metrics: &'a Metrics,
    policy_like: &'a RolloutMetrics,
}

/// Run `pcm train-dynamics`.
pub fn run(args: Args) -> anyhow::Result<()> {
    let file: TrainFile = config::load_or_default(args.config.as_deref())?;
    let ds = read_data(&args)?;
    if let Some(dir) = &args.eval {
        return run_eval(&args, dir, &ds, &file.eval);
    }
    let Some(out) = args.out.clone() else {
        bail!("--out DIR is required for training (or use --eval DIR)");
    };
    let preset = args.preset.or(file.preset).unwrap_or(Preset::Default);
    let mut cfg = resolve_config(preset, file.train.as_ref(), args.config.as_deref())?;
    if let Some(v) = args.variant {
        cfg.variant = v;
        if cfg.target.is_some_and(|t| t != v.default_target()) && file.train.is_none() {
            cfg.target = None;
        }
    }
    if let Some(e) = args.epochs {
        cfg.epochs = e;
    }
    if let Some(lr) = args.lr {
        cfg.lr = lr;
    }
    if let Some(s) = args.seed {
        cfg.seed = s;
    }
    if let Some(t) = args.threads {
        cfg.threads = t;
    }
    cfg.validate()?;
    if out.is_file() {
        bail!("--out {} is a file; expected a directory", out.display());
    }
    std::fs::create_dir_all(&out).with_context(|| format!("cannot create {}", out.display()))?;
    let log_path = args
        .log
        .clone()
        .unwrap_or_else(|| out.join("train-dynamics.mcap"));
    crate::paths::check_output_path(&log_path, "log")?;
    if same_file(&log_path, &args.data) {
        bail!(
            "the log {} would overwrite the data {}; give another --log",
            log_path.display(),
            args.data.display()
        );
    }
    let opts = LoggerOptions::default()
        .with_metadata("command", "train-dynamics")
        .with_metadata("data", args.data.display().to_string())
        .with_metadata("config", serde_json::to_string(&cfg).unwrap_or_default());
    let mut log = Logger::create(&log_path, opts)
        .with_context(|| format!("cannot create log {}", log_path.display()))?;
    let stop = pcm_signal::install()?;

    let bar = crate::progress::bar(cfg.epochs as u64, "training");
    let mut log_err = None;
    let result = pcm_surrogate::train(&ds, &cfg, |r| {
        bar.set_position(r.epoch as u64);
        bar.set_prefix(format!(
            "train {:.4} | val {:.4} ({:.2} mm) | lr {:.1e}",
            r.train_rmse, r.val_rmse_norm, r.val_rmse_mm, r.lr
        ));
        if let Err(e) = log_epoch(&mut log, r) {
            log_err.get_or_insert(e);
        }
        !stop.load(Ordering::Relaxed)
    });
    bar.finish_and_clear();
    let outcome = match result {
        Ok(o) => o,
        Err(e) => {
            log.finish()?;
            return Err(e).context(format!(
                "training on {} failed; nothing was written to {}",
                args.data.display(),
                out.display()
            ));
        }
    };
    if let Some(e) = log_err {
        return Err(e).context("writing the training log");
    }
    if outcome.stopped_early {
        log.finish()?;
        bail!(
            "interrupted after epoch {}: no model written (the log {} holds what ran)",
            outcome.epochs.len(),
            log_path.display()
        );
    }
    let model = outcome.model;
    let policy_like = twin_rollouts(&model)?;
    pcm_surrogate::io::save(&model, &out)?;
    let mut finals: Vec<(&str, f64)> = vec![
        ("train_rmse_norm", outcome.train_metrics.rmse_norm),
        ("train_rmse_mm", outcome.train_metrics.rmse_mm),
        ("val_rmse_norm", outcome.val_metrics.rmse_norm),
        ("val_rmse_mm", outcome.val_metrics.rmse_mm),
        ("val_r2", outcome.val_metrics.r2),
        ("policy_like_rollout_final_mm", policy_like.final_mean_mm),
        ("train_seconds", outcome.train_seconds),
    ];
    finals.retain(|(_, v)| v.is_finite());
    log.metrics(
        log.now_ns(),
        "train-dynamics/final",
        outcome.epochs.len() as u64,
        &finals,
    )?;
    log.finish()?;
    let summary = TrainSummary {
        out: &out,
        log: &log_path,
        variant: cfg.variant,
        preset,
        epochs_run: outcome.epochs.len(),
        train_seconds: outcome.train_seconds,
        train: &outcome.train_metrics,
        validation: &outcome.val_metrics,
        policy_like: &policy_like,
    };
    if args.json {
        println!("{}", serde_json::to_string_pretty(&summary)?);
    } else {
        println!(
            "trained the {} surrogate ({} preset, {} epochs, {:.1} s) → {}",
            cfg.variant,
            match preset {
                Preset::Paper => "paper",
                Preset::Default => "default",
            },
            summary.epochs_run,
            summary.train_seconds,
            out.display()
        );
        print_metrics("train", &outcome.train_metrics);
        print_metrics("validation", &outcome.val_metrics);
        print_rollout("policy-like vs twin", &policy_like);
        println!("log: {}", log_path.display());
    }
    Ok(())
}

/// Per-epoch metrics to `/train/metrics`.
fn log_epoch(log: &mut Logger, r: &pcm_surrogate::EpochReport) -> Result<(), pcm_log::LogError> {
    log.metrics(
        pcm_log::secs_to_ns(r.elapsed_s),
        "train-dynamics",
        r.epoch as u64,
        &[
            ("lr", r.lr),
            ("train_loss", r.train_loss),
            ("train_rmse", r.train_rmse),
            ("val_rmse_norm", r.val_rmse_norm),
            ("val_rmse_mm", r.val_rmse_mm),
        ],
    )
}

/// The preset's configuration with the `[train]` table of the config file on top.
fn resolve_config(
    preset: Preset,
    table: Option<&toml::Table>,
    path: Option<&Path>,
) -> anyhow::Result<TrainConfig> {
    let base = TrainConfig::preset(preset);
    let Some(table) = table else {
        return Ok(base);
    };
    let mut merged = toml::Table::try_from(&base).context("serialising the preset")?;
    for (k, v) in table {
        merged.insert(k.clone(), v.clone());
    }
    let name = path.map_or_else(|| "config".to_string(), |p| p.display().to_string());
    merged
        .try_into()
        .map_err(|e| anyhow::anyhow!("config file {name}: [train]: {e}"))
}

/// The dataset in `path`: an MCAP log (by extension `.mcap` or by its magic bytes) through
/// [`pcm_data::mcap`], printing its warnings on stderr; anything else as CSV.
fn read_data(args: &Args) -> anyhow::Result<Dataset> {
    let path = args.data.as_path();
    let mcap_ext = path
        .extension()
        .is_some_and(|e| e.eq_ignore_ascii_case("mcap"));
    if mcap_ext || pcm_data::mcap::is_mcap(path) {
        // One surrogate window at least. dt is the median interval between the log's commands:
        // training takes its dt from the data, so there is no other dt to hold the log to.
        let mut options =
            pcm_data::mcap::McapOptions::default().with_min_rows(pcm_surrogate::MIN_ROWS);
        if let Some(d) = args.max_dt_deviation {
            options.max_dt_deviation = d;
        }
        if let Some(a) = args.max_position_age_s {
            options.max_position_age_s = Some(a);
        }
        let read = pcm_data::mcap::read(path, &options)?;
        eprintln!("{}", read.summary());
        for line in read.notices() {
            eprintln!("{line}");
        }
        return Ok(read.dataset);
    }
    Ok(Dataset::read_csv(path)?)
}

/// Whether `a` and `b` name the same existing file.
fn same_file(a: &Path, b: &Path) -> bool {
    match (a.canonicalize(), b.canonicalize()) {
        (Ok(a), Ok(b)) => a == b,
        _ => false,
    }
}

/// Policy-like rollouts (200 episodes of 10 random increments of up to 100 kPa from rest)
/// against the noise-free default twin.
fn twin_rollouts(model: &SurrogateModel) -> anyhow::Result<RolloutMetrics> {
    let twin = Twin::new(TwinConfig {
        noise_mm: 0.0,
        ..TwinConfig::default()
    })?;
    Ok(policy_like_rollouts(model, &twin, 200, 10, 100.0, 7)?)
}

fn run_eval(args: &Args, dir: &Path, ds: &Dataset, opts: &EvalOptions) -> anyhow::Result<()> {
    let model = pcm_surrogate::io::load(dir)?;
    let metrics = evaluate(&model, ds, opts)?;
    let policy_like = twin_rollouts(&model)?;
    if let Some(path) = &args.dump {
        crate::paths::check_output_path(path, "dump")?;
        dump(&model, ds, args.dump_windows, path)?;
    }
    let summary = EvalSummary {
        model: dir,
        data: &args.data,
        variant: model.variant(),
        metrics: &metrics,
        policy_like: &policy_like,
    };
    if args.json {
        println!("{}", serde_json::to_string_pretty(&summary)?);
    } else {
        println!(
            "{} surrogate {} on {}:",
            model.variant(),
            dir.display(),
            args.data.display()
        );
        print_metrics("data", &metrics);
        print_rollout("policy-like vs twin", &policy_like);
    }
    Ok(())
}

#[derive(Debug, Serialize)]
struct Dump {
    window: usize,
    input_size: usize,
    inputs: Vec<Vec<Vec<f32>>>,
    outputs: Vec<[f32; 3]>,
    positions: Vec<[f64; 3]>,
}

/// The first `n` windows of `ds` through the network, for checking the weights elsewhere.
fn dump(model: &SurrogateModel, ds: &Dataset, n: usize, path: &Path) -> anyhow::Result<()> {
    let norm = &model.meta.normalisation;
    let set = WindowSet::<f32>::build("dump data", ds, model.variant(), model.target(), norm)?;
    let n = n.min(set.len());
    let ni = set.input_size;
    let per = pcm_surrogate::WINDOW * ni;
    let mut ws = model.workspace(n);
    let mut out = vec![0.0f32; n * 3];
    model
        .lstm
        .forward(&set.inputs[..n * per], n, &mut ws, &mut out);
    let d = Dump {
        window: pcm_surrogate::WINDOW,
        input_size: ni,
        inputs: (0..n)
            .map(|w| {
                (0..pcm_surrogate::WINDOW)
                    .map(|t| set.inputs[(w * pcm_surrogate::WINDOW + t) * ni..][..ni].to_vec())
                    .collect()
            })
            .collect(),
        outputs: (0..n)
            .map(|w| [out[3 * w], out[3 * w + 1], out[3 * w + 2]])
            .collect(),
        positions: (0..n)
            .map(|w| {
                norm.output_to_position(model.target(), &out[3 * w..3 * w + 3], &set.current[w])
            })
            .collect(),
    };
    let text = serde_json::to_vec_pretty(&d)?;
    pcm_core::fsio::write_atomic(path, |w| w.write_all(&text))?;
    Ok(())
}

fn print_metrics(what: &str, m: &Metrics) {
    println!(
        "  {what:<12} one-step RMSE {:.4} normalised, {:.2} mm (x {:.2}, y {:.2}, z {:.2}); R² {:.4} ({} windows)",
        m.rmse_norm,
        m.rmse_mm,
        m.rmse_mm_axis[0],
        m.rmse_mm_axis[1],
        m.rmse_mm_axis[2],
        m.r2,
        m.windows
    );
    if let Some(r) = &m.rollout {
        print_rollout(&format!("{what} rollout"), r);
    }
}

fn print_rollout(what: &str, r: &RolloutMetrics) {
    println!(
        "  {what}: {}-step open loop, {} rollouts: RMSE {:.2} mm, final error mean {:.2} mm, p90 {:.2} mm",
        r.horizon, r.rollouts, r.rmse_mm, r.final_mean_mm, r.final_p90_mm
    );
}
