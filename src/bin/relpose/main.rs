//! The relpose command line. Poses everywhere map points of scan A's camera frame (OpenCV:
//! x right, y down, z forward, metres) into scan B's: p_B = R p_A + t.

// First, so that its println!, print! and eprintln! are the ones every command uses.
#[macro_use]
mod terminal;

mod align;
mod args;
mod commands;
mod common;
mod eval;
mod evaluate;
mod fit;
mod networks;
mod process;
mod scans;

use align::*;
use args::*;
use clap::{Args, Parser, Subcommand};
use commands::*;
use common::*;
use eval::*;
use evaluate::*;
use fit::*;
use networks::*;
use relpose::geom::Intrinsics;
use relpose::geom::distortion::Distortion;
use relpose::pipeline::build::DeviceChoice;
use relpose::scan::{FrameSource, TUM_DEFAULT_INTRINSICS, sheet};
use relpose::{Compute, Error, Gpu, Result, Scan};
use scans::*;
use std::path::PathBuf;
use std::process::ExitCode;

#[global_allocator]
static ALLOCATOR: process::Reporting = process::Reporting;

#[derive(Parser)]
#[command(
    name = "relpose",
    version,
    about = "Relative pose between two RGB-D scans, even without overlap, via scene completion"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

fn main() -> ExitCode {
    // SIGPIPE stays ignored (Rust's default): a reader that leaves early makes writes to stdout
    // fail, and `terminal` then stops printing while the work and its files go on.
    process::set_up();
    let cli: Cli = process::parse();
    relpose::net::keep_freed_memory();
    let result = match &cli.command {
        Command::Info => info(),
        Command::Scan {
            command:
                ScanCommand::Show {
                    frame,
                    size,
                    out,
                    scale,
                    device,
                },
        } => scan_show(frame, *size, out, *scale, *device),
        Command::Synth { command, generate } => synth(command, generate),
        Command::Align {
            a,
            b,
            pipeline,
            json,
            ply,
            ply_png,
            png,
            verbose,
        } => align(
            a,
            b,
            pipeline,
            AlignOutputs {
                json,
                ply,
                ply_png: *ply_png,
                png,
            },
            *verbose,
        ),
        Command::Batch {
            pairs,
            out,
            shard,
            candidates,
            pipeline,
        } => match batch(pairs, out, *shard, *candidates, pipeline) {
            Ok(code) => return with_stdout_checked(code),
            Err(e) => Err(e),
        },
        Command::Pairs {
            dir,
            per_bucket,
            seed,
            frames,
            intrinsics,
            dist,
            out,
        } => frame_pairs(
            dir,
            *per_bucket,
            *seed,
            *frames,
            relpose::pipeline::pairs::TumCamera {
                intrinsics: *intrinsics,
                distortion: *dist,
            },
            out,
        ),
        Command::Eval { command } => eval(command),
        Command::Complete {
            frame,
            weights,
            config,
            out,
            scale,
            device,
        } => complete(frame, weights, config, out, *scale, *device),
        Command::Train {
            data,
            config,
            out,
            steps,
            pairs_per_batch,
            seed,
            checkpoint_every,
            validate_every,
            validate_views,
            lr_drop_at,
            resume,
            init,
            observe,
            descriptor,
        } => train(
            data,
            config,
            out,
            *steps,
            *pairs_per_batch,
            *seed,
            *checkpoint_every,
            (*validate_every, *validate_views),
            *lr_drop_at,
            (*resume, init.clone()),
            *observe,
            descriptor,
        ),
        Command::Tune {
            pairs,
            data,
            start,
            per_bucket,
            iterations,
            layers,
            out,
            device,
            pipeline: true,
            weights,
            config,
            descriptors,
            describer,
            ..
        } => tune_pipeline(
            pairs,
            data,
            &PipelineArgs {
                weights: weights.clone(),
                config: config.clone(),
                params: start.clone(),
                descriptors: *descriptors,
                describer: describer.clone(),
                steps: None,
                top: relpose::pipeline::TOP,
                no_refine: false,
                no_identity: false,
                fallback: false,
                up_tolerance: relpose::pipeline::UP_TOLERANCE_DEG,
                no_up: false,
                no_geometric: false,
                no_geometric_exit: false,
                sensor_params: None,
                one_model: true,
                device: *device,
            },
            *per_bucket,
            (*iterations, *layers),
            out,
        ),
        Command::Select { results, refit } => select(results, refit),
        Command::Calibrate {
            results,
            from_evidence: true,
            refit,
            ..
        } => calibrate_from_evidence(results, refit),
        Command::Calibrate {
            results,
            fallback: true,
            refit,
            ..
        } => calibrate_fallback(results, refit),
        Command::Calibrate { results, refit, .. } => calibrate(results, refit),
        Command::Tune {
            pairs,
            data,
            input,
            start,
            per_bucket,
            iterations,
            layers,
            out,
            device,
            descriptors,
            descriptor_net,
            ..
        } => tune(
            pairs,
            data,
            (
                *input,
                descriptor_net.as_ref().map(|w| {
                    (
                        w,
                        descriptors.unwrap_or(relpose::pipeline::Descriptors::Learned),
                    )
                }),
            ),
            start,
            *per_bucket,
            (*iterations, *layers),
            out,
            *device,
        ),
    };
    match result {
        Ok(()) => with_stdout_checked(ExitCode::SUCCESS),
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::FAILURE
        }
    }
}

/// `code`, unless stdout could not be written (a full device): then that is said, exit 1.
fn with_stdout_checked(code: ExitCode) -> ExitCode {
    match terminal::stdout_failure() {
        Some(e) => {
            eprintln!("error: writing to stdout: {e}");
            ExitCode::FAILURE
        }
        None => code,
    }
}
