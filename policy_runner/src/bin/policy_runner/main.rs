//! `policy_runner`: the BC-RNN trainer (`policy_runner train ...`) and, built with the feature
//! `node`, the ROS 2 node that deploys a checkpoint in the TAMP-gated loop (any other first
//! argument goes to the node).

use std::io::IsTerminal;
use std::path::PathBuf;

use anyhow::Context;
use clap::{Args, Parser, Subcommand};
use indicatif::{ProgressBar, ProgressStyle};

use policy_runner::data::Dataset;
use policy_runner::model::ModelConfig;
use policy_runner::train::{git_commit, TrainConfig, Trainer};

#[derive(Parser)]
#[command(
    name = "policy_runner",
    about = "BC-RNN policies for the TAMP-gated loop",
    version
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Train robomimic's BC-RNN-GMM on the .npz that `hitl_bags export` writes.
    Train(TrainArgs),
    /// Replay demos through a checkpoint as it is deployed (LSTM reset every seq_len steps,
    /// sampled mixture component) and report its action error against the demos' actions.
    Eval(EvalArgs),
}

#[derive(Args)]
struct TrainArgs {
    /// The training data (`hitl_bags export ... -o DEMOS.npz`).
    #[arg(long)]
    data: PathBuf,
    /// The task; must be the data's `env_name`.
    #[arg(long)]
    task: String,
    /// Output folder (config.json, log.jsonl, ckpt_<step>.safetensors, last.safetensors).
    #[arg(long)]
    out: PathBuf,
    /// Seed of the weights and the batches.
    #[arg(long)]
    seed: u64,
    /// Optimizer updates in all (robomimic's paper schedule: 200000).
    #[arg(long, default_value_t = 1000)]
    steps: u64,
    /// Windows per batch.
    #[arg(long, default_value_t = 100)]
    batch: usize,
    /// Learning rate (Adam).
    #[arg(long, default_value_t = 1e-3)]
    lr: f64,
    /// Steps between checkpoints (each with the validation loss).
    #[arg(long, default_value_t = 500)]
    ckpt_every: u64,
    /// Steps between log.jsonl lines.
    #[arg(long, default_value_t = 100)]
    log_every: u64,
    /// CPU threads for candle and rayon (default: all cores).
    #[arg(long)]
    threads: Option<usize>,
    /// Continue the run of this checkpoint (same data, seed, batch, lr) up to --steps.
    #[arg(long)]
    resume: Option<PathBuf>,
    /// LSTM hidden size.
    #[arg(long, default_value_t = 400)]
    hidden: usize,
    /// LSTM layers.
    #[arg(long, default_value_t = 2)]
    layers: usize,
    /// GMM modes.
    #[arg(long, default_value_t = 5)]
    modes: usize,
    /// Training window length and deployment reset period.
    #[arg(long, default_value_t = 10)]
    seq_len: usize,
    /// Drop each demo's leading idle samples (the operator's reaction time after the
    /// hand-off: no motion, no gripper change). Off by default: on Square it made the policy
    /// worse (policy_runner/README.md).
    #[arg(long)]
    trim_idle_start: bool,
    /// Action components whose standard deviation over the training demos is at most this
    /// (exported units, [-1, 1]) are held at their mean and left out of the loss: fitted, their
    /// scale collapses to min_std and swamps the other components' training (decision 0011).
    #[arg(long, default_value_t = policy_runner::train::HOLD_ACTION_STD)]
    hold_action_std: f64,
    /// Learn every action component, however constant (robomimic's way).
    #[arg(long, conflicts_with = "hold_action_std")]
    learn_constant_actions: bool,
    /// How the network sees the observation's quaternions (the end effector's, each
    /// object's): `quaternion`, as they are (robomimic), or `rot6d`, the first two columns of
    /// their rotation matrix (the same for q and -q, continuous; decision 0013).
    #[arg(long, value_enum, default_value_t = Rotations::Quaternion)]
    rotations: Rotations,
    /// Normalize the network's inputs by the training data's mean and standard deviation
    /// (+ 1e-3), recorded in the checkpoint and applied by the deployed policy (robomimic's
    /// `hdf5_normalize_obs`; off in the paper's low-dim runs, so off by default).
    #[arg(long)]
    normalize_obs: bool,
    /// Also feed the network each pose's position in each other pose's frame (the end
    /// effector's and every object's, e.g. Coffee's pod in the machine's frame: robosuite's
    /// `{obj}_to_robot0_eef_pos`, mimicgen's `pod_pos_rel_pod_holder`; decision 0014).
    #[arg(long)]
    relative_positions: bool,
    /// Model each action component divided by 1.25 × its largest magnitude in the training
    /// demos (at most 1), so that their range fills the network's tanh means; the deployed
    /// policy multiplies back (decision 0014). The exporter's actions use a few percent of
    /// [-1, 1] (a human segment moves at centimetres per second of a 1 m/s range).
    #[arg(long)]
    scale_actions: bool,
}

/// `train --rotations`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
enum Rotations {
    /// The quaternions as they are.
    Quaternion,
    /// Six values per rotation.
    Rot6d,
}

/// The action components, in the exporter's order.
const ACTION_NAMES: [&str; 7] = ["x", "y", "z", "rx", "ry", "rz", "gripper"];

#[derive(Args)]
struct EvalArgs {
    /// The demos (`hitl_bags export ... -o DEMOS.npz`).
    #[arg(long)]
    data: PathBuf,
    /// The checkpoint (`.safetensors` with its `.json` sidecar).
    #[arg(long)]
    checkpoint: PathBuf,
    /// Which demos: `valid` (mask/valid) or `train` (mask/train).
    #[arg(long, default_value = "valid")]
    split: String,
    /// Seed of the component draws.
    #[arg(long, default_value_t = 0)]
    seed: u64,
}

/// Open-loop replay: every demo from its first step, each observation from the demo (not from
/// the policy's own actions), so the error says how well the policy imitates, not how it
/// recovers. Leading idle samples are dropped as the training run dropped them.
fn eval(a: EvalArgs) -> anyhow::Result<()> {
    let mut policy = policy_runner::Policy::load(&a.checkpoint)
        .with_context(|| format!("checkpoint {}", a.checkpoint.display()))?;
    let meta = policy.meta().clone();
    let mut data = Dataset::load(&a.data, &meta.task)
        .with_context(|| format!("refusing the data {}", a.data.display()))?;
    if meta.train.trim_idle_start {
        data.trim_idle_starts();
    }
    meta.check_obs_keys(&data.obs_keys).with_context(|| {
        format!(
            "{} does not fit {}",
            a.checkpoint.display(),
            a.data.display()
        )
    })?;
    let demos = match a.split.as_str() {
        "valid" => &data.valid,
        "train" => &data.train,
        other => anyhow::bail!("--split {other}: one of valid, train"),
    };
    anyhow::ensure!(!demos.is_empty(), "--split {}: no demos", a.split);
    policy.set_seed(a.seed);
    let d = data.obs_dim();
    let mut abs = [0.0f64; policy_runner::ACTION_DIM];
    let mut n = 0usize;
    for demo in demos {
        policy.reset();
        for t in 0..demo.len {
            let act = policy.act(&demo.obs[t * d..(t + 1) * d])?;
            for (j, e) in abs.iter_mut().enumerate() {
                *e += f64::from((act[j] - demo.actions[t * 7 + j]).abs());
            }
            n += 1;
        }
    }
    let mae: Vec<f64> = abs.iter().map(|e| e / n as f64).collect();
    eprintln!(
        "policy_runner eval: {} {} demos, {n} steps; mean |action error| per dim (x y z rx ry rz gripper): {}",
        demos.len(),
        a.split,
        mae.iter().map(|e| format!("{e:.4}")).collect::<Vec<_>>().join(" ")
    );
    println!(
        "{}",
        serde_json::json!({
            "checkpoint": a.checkpoint.display().to_string(),
            "step": meta.step,
            "split": a.split,
            "demos": demos.len(),
            "steps": n,
            "action_mae": mae,
        })
    );
    Ok(())
}

fn train(a: TrainArgs) -> anyhow::Result<()> {
    let threads = a
        .threads
        .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()))
        .max(1);
    // candle's CPU kernels read RAYON_NUM_THREADS; rayon's global pool is set to the same.
    std::env::set_var("RAYON_NUM_THREADS", threads.to_string());
    rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build_global()
        .ok();
    let mut data = Dataset::load(&a.data, &a.task)
        .with_context(|| format!("refusing the training data {}", a.data.display()))?;
    if a.trim_idle_start {
        let dropped = data.trim_idle_starts();
        eprintln!(
            "policy_runner train: dropped {dropped} leading idle samples (--trim-idle-start)"
        );
    }
    let mut tc = TrainConfig::new(a.seed);
    tc.steps = a.steps;
    tc.batch = a.batch;
    tc.lr = a.lr;
    tc.ckpt_every = a.ckpt_every;
    tc.log_every = a.log_every;
    tc.threads = threads;
    tc.trim_idle_start = a.trim_idle_start;
    tc.hold_action_std = (!a.learn_constant_actions).then_some(a.hold_action_std);
    tc.normalize_obs = a.normalize_obs;
    tc.scale_actions = a.scale_actions;
    let commit = git_commit(&std::env::current_dir().unwrap_or_default());
    let mut trainer = match &a.resume {
        Some(ck) => Trainer::resume(data, ck, tc, commit)
            .with_context(|| format!("cannot resume from {}", ck.display()))?,
        None => {
            let model = ModelConfig {
                hidden: a.hidden,
                layers: a.layers,
                modes: a.modes,
                seq_len: a.seq_len,
                rot6d_at: match a.rotations {
                    Rotations::Quaternion => Vec::new(),
                    Rotations::Rot6d => policy_runner::quaternion_offsets(&data.obs_keys),
                },
                relative_at: if a.relative_positions {
                    policy_runner::pose_offsets(&data.obs_keys)
                } else {
                    Vec::new()
                },
                ..ModelConfig::robomimic(data.obs_dim())
            };
            Trainer::new(data, model, tc, commit)?
        }
    };
    eprintln!(
        "policy_runner train: task {}, {} train / {} valid demos, obs {:?}, {} parameters, {} threads",
        trainer.data().task,
        trainer.data().train.len(),
        trainer.data().valid.len(),
        trainer
            .data()
            .obs_keys
            .iter()
            .map(|k| format!("{}[{}]", k.name, k.dim))
            .collect::<Vec<_>>(),
        trainer.model.param_count(),
        threads
    );
    if !trainer.model.rot6d_at.is_empty() {
        eprintln!(
            "policy_runner train: the quaternions at {:?} enter the network as 6 values each (--rotations rot6d)",
            trainer.model.rot6d_at
        );
    }
    if !trainer.model.relative_at.is_empty() {
        eprintln!(
            "policy_runner train: the poses at {:?} also enter as each one's position in each other's frame (--relative-positions)",
            trainer.model.relative_at
        );
    }
    if !trainer.model.action_scale.is_empty() {
        eprintln!(
            "policy_runner train: actions modelled divided by {:?} (--scale-actions)",
            trainer.model.action_scale
        );
    }
    if !trainer.model.obs_mean.is_empty() {
        eprintln!(
            "policy_runner train: inputs normalized by the training data's mean and std (--normalize-obs)"
        );
    }
    let held: Vec<String> = trainer
        .model
        .constant_actions
        .iter()
        .enumerate()
        .filter_map(|(j, v)| v.map(|v| format!("{} = {v:.2e}", ACTION_NAMES[j])))
        .collect();
    if !held.is_empty() {
        eprintln!(
            "policy_runner train: held, not learned (std <= {:?} over the training demos): {}",
            trainer.config.hold_action_std.unwrap_or(0.0),
            held.join(", ")
        );
    }
    let bar = ProgressBar::new(trainer.config.steps);
    if !std::io::stderr().is_terminal() {
        bar.set_draw_target(indicatif::ProgressDrawTarget::hidden());
    }
    bar.set_style(
        ProgressStyle::with_template(
            "{elapsed_precise} [{bar:30}] {pos}/{len} {msg} ETA {eta_precise}",
        )
        .unwrap_or_else(|_| ProgressStyle::default_bar())
        .progress_chars("=> "),
    );
    bar.set_position(trainer.step_count());
    let summary = trainer.run(&a.out, |p| {
        bar.set_position(p.step);
        bar.set_message(format!("loss {:.3} {:.0} seq/s", p.loss, p.seq_per_s));
    })?;
    bar.finish_and_clear();
    println!("{}", serde_json::to_string(&summary)?);
    Ok(())
}

/// The node (feature `node`): replaced by `mod node;` when the node is built in.
#[cfg(feature = "node")]
mod node;

/// The ROS 2 node (`ros2 run policy_runner policy_runner --ros-args ...`); it reads the
/// command line itself.
#[cfg(feature = "node")]
fn run_node(_args: Vec<String>) -> ! {
    let code = node::main();
    std::process::exit(if code == std::process::ExitCode::SUCCESS {
        0
    } else {
        1
    })
}

#[cfg(not(feature = "node"))]
fn run_node(_args: Vec<String>) -> ! {
    eprintln!("policy_runner was built without its node (feature `node`)");
    std::process::exit(2)
}

const SUBCOMMANDS: [&str; 5] = ["train", "eval", "help", "--help", "-h"];

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().collect();
    let first = args.get(1).map(String::as_str);
    if !first.is_some_and(|a| SUBCOMMANDS.contains(&a) || a == "--version" || a == "-V") {
        run_node(args);
    }
    match Cli::parse().command {
        Command::Train(a) => train(a),
        Command::Eval(a) => eval(a),
    }
}
