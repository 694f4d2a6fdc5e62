//! A whole training run with checkpoints, validation and a log.

use super::*;

/// Where and how [`run`] trains.
#[derive(Clone, Debug)]
pub struct RunOptions {
    /// Checkpoints, weights, `options.json` and `train.log` go here.
    pub out: PathBuf,
    /// Continue from `out/checkpoint.safetensors`.
    pub resume: bool,
    /// Start a new run from these weights instead of a random initialisation (fine-tuning).
    pub init: Option<PathBuf>,
    /// Validate on the val split every this many steps (0 = never).
    pub validate_every: usize,
    /// Views of the val split used for validation.
    pub validate_views: usize,
}

/// What [`run`] reports as it goes.
pub enum RunEvent {
    /// The run begins.
    Started {
        /// The network's parameter count.
        parameters: usize,
        /// The step it starts from (above 0 when resumed).
        first_step: usize,
    },
    /// A step was taken.
    Step {
        /// Steps taken so far.
        step: usize,
        /// That step's total loss.
        loss: f64,
        /// Samples per second since the run began.
        rate: f64,
    },
    /// A line for the person watching (validation results, a fallback taken).
    Note(String),
}

/// A whole training run: every step logged to `train.log`, checkpoints and weights (f32 and
/// f16) written atomically every `checkpoint_every` steps and at the end, validation against
/// the nearest-column baseline every `validate_every` steps.
pub fn run(
    opts: TrainOptions,
    data: &Path,
    run: &RunOptions,
    mut report: impl FnMut(RunEvent),
) -> Result<Trainer> {
    use crate::eval::completion::{evaluate, evaluation_views};
    use crate::net::complete::Completer;
    use std::io::Write;
    opts.check()?;
    let out = &run.out;
    crate::files::create_out_dir(out)?;
    let checkpoint = out.join("checkpoint.safetensors");
    let mut trainer = if run.resume {
        Trainer::resume(opts.clone(), data, &checkpoint)?
    } else {
        let mut t = Trainer::new(opts.clone(), data)?;
        if let Some(init) = &run.init {
            t.load_weights(init)?;
        }
        t
    };
    crate::files::write_json(&out.join("options.json"), &opts, "training options")?;
    report(RunEvent::Started {
        parameters: trainer.net.spec.parameter_count(),
        first_step: trainer.step,
    });
    let log_path = out.join("train.log");
    let mut log = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(&log_path)
        .map_err(|e| Error::io(&log_path, e))?;
    let val_views = match run.validate_every {
        0 => Vec::new(),
        _ => match evaluation_views(data, Split::Val, run.validate_views) {
            Ok(v) => v,
            Err(e) => {
                report(RunEvent::Note(format!("{e}; training without validation")));
                Vec::new()
            }
        },
    };
    // Completion errors say nothing of a descriptor-stage network.
    let validate_every = if val_views.is_empty() || opts.stage == Stage::Descriptor {
        0
    } else {
        run.validate_every
    };
    let start = std::time::Instant::now();
    let first = trainer.step;
    let samples = 2.0 * opts.pairs_per_batch as f64;
    while trainer.step < opts.steps {
        let (parts, total) = trainer.step()?;
        // A diverged run stops before it overwrites the last good checkpoint.
        if !total.is_finite() {
            return Err(Error::BadInput(format!(
                "training diverged: the loss is {total} at step {}; {} holds the last good state",
                trainer.step,
                checkpoint.display()
            )));
        }
        let rate = samples * (trainer.step - first) as f64 / start.elapsed().as_secs_f64();
        report(RunEvent::Step {
            step: trainer.step,
            loss: total,
            rate,
        });
        let terms: String = LOSS_TERMS
            .iter()
            .zip(parts)
            .map(|(name, v)| format!(" {name} {v:.5}"))
            .collect();
        let _ = writeln!(
            log,
            "step {} loss {total:.5}{terms} samples/s {rate:.2}",
            trainer.step
        );
        if trainer.step % opts.checkpoint_every == 0 || trainer.step == opts.steps {
            trainer.save_checkpoint(&checkpoint)?;
            trainer.save_weights(&out.join("weights.safetensors"))?;
            trainer.net.save_f16(&out.join("weights-f16.safetensors"))?;
        }
        if validate_every > 0 && (trainer.step % validate_every == 0 || trainer.step == opts.steps)
        {
            // The whole face always; a sensor window too when training sees windows.
            let mut observations = vec![Observation::Full];
            if opts.observation != Observation::Full {
                observations.push(Observation::Kinect);
            }
            for observation in observations {
                let (model, baseline) = evaluate(
                    &Completer::candle(&trainer.net),
                    &val_views,
                    observation,
                    |_| {},
                )?;
                let line = format!(
                    "validation step {} observation {observation:?} views {} depth_l1 {:.4} (nearest-column {:.4}, {:.1}% below) normal_deg {:.2} ({:.2}) semantic_acc {:.1} ({:.1})",
                    trainer.step,
                    model.views,
                    model.depth_l1(),
                    baseline.depth_l1(),
                    100.0 * (1.0 - model.depth_l1() / baseline.depth_l1()),
                    model.normal_mean_deg(),
                    baseline.normal_mean_deg(),
                    model.semantic_accuracy(),
                    baseline.semantic_accuracy()
                );
                let _ = writeln!(log, "{line}");
                report(RunEvent::Note(line));
            }
        }
    }
    Ok(trainer)
}
