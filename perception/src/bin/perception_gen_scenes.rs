//! Writes seeded synthetic scenes of the tasks in the bench's format.
//!
//! ```text
//! perception_gen_scenes --out DIR [--tasks square,stack_three,coffee] [--seeds N | --seed-range A..B]
//!                       [--width 640] [--height 480] [--noiseless]
//! ```
//! Writes `DIR/models.json` (+ one PLY per model, all tasks' models), `DIR/models_<task>.json`
//! (the same PLYs, one task's models) and `DIR/<task>_<seed>.json` + `.ply` per scene.

use std::path::PathBuf;

use anyhow::{bail, Context, Result};
use perception::model::save_models_json;
use perception::render::DepthNoise;
use perception::synth::{all_models, generate, task_models, Task};

fn main() -> Result<()> {
    let mut out: Option<PathBuf> = None;
    let mut tasks: Vec<Task> = Task::ALL.to_vec();
    let mut seeds: Vec<u64> = (0..5).collect();
    let (mut width, mut height) = (640usize, 480usize);
    let mut noise = DepthNoise::default();
    let mut args = std::env::args().skip(1);
    while let Some(a) = args.next() {
        let mut val = || args.next().with_context(|| format!("{a} needs a value"));
        match a.as_str() {
            "--out" => out = Some(PathBuf::from(val()?)),
            "--tasks" => {
                tasks = val()?
                    .split(',')
                    .map(|s| Task::from_name(s).with_context(|| format!("unknown task {s:?}")))
                    .collect::<Result<_>>()?;
            }
            "--seeds" => seeds = (0..val()?.parse::<u64>()?).collect(),
            "--seed-range" => {
                let v = val()?;
                let (a, b) = v.split_once("..").context("--seed-range wants A..B")?;
                seeds = (a.parse::<u64>()?..b.parse::<u64>()?).collect();
            }
            "--width" => width = val()?.parse()?,
            "--height" => height = val()?.parse()?,
            "--noiseless" => noise = DepthNoise::none(),
            "-h" | "--help" => {
                println!("perception_gen_scenes --out DIR [--tasks square,stack_three,coffee] [--seeds N | --seed-range A..B] [--width 640] [--height 480] [--noiseless]");
                return Ok(());
            }
            other => bail!("unknown argument {other:?} (try --help)"),
        }
    }
    let out = out.context("--out DIR is required")?;
    let models_path = save_models_json(&all_models(), &out, "models.json")?;
    eprintln!("wrote {}", models_path.display());
    for task in Task::ALL {
        save_models_json(
            &task_models(task),
            &out,
            &format!("models_{}.json", task.name()),
        )?;
    }
    for task in tasks {
        for &seed in &seeds {
            let path = generate(task, seed, width, height).write(&out, &noise)?;
            println!("{}", path.display());
        }
    }
    Ok(())
}
