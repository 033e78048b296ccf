//! The ping process's sweep: every payload × pacing × transport case, split
//! into rounds with the transport order rotated, pooled, compared with ours and
//! reported.

use std::path::Path;
use std::time::Instant;

use anyhow::{Context, Result, bail};
use serde_json::{Value, json};

use crate::REPLY_TIMEOUT;
use crate::cli::{Args, PayloadKind, Transport};
use crate::measure::{Pacing, Samples};
use crate::ping::run_pair;
use crate::report::{QS, machine, print_table, stats_json};
use crate::sched::apply_sched;

/// The pooled samples of one transport at one payload, pacing by pacing, or the
/// error that ended it.
type TransportResult = Result<Vec<(Pacing, Samples)>, String>;

/// Runs the sweep, prints the table and writes the JSON; an error if any case
/// failed.
pub fn ping(mut args: Args) -> Result<()> {
    args.apply_quick();
    let sched = apply_sched(args.ping_cpu, args.fifo, "ping");
    let pacings = pacings(&args);
    let started = Instant::now();
    let machine = machine();
    let mut results = Vec::new();
    for &payload in &args.payloads {
        let acc = run_rounds(&args, payload, &pacings);
        let mut block = payload_rows(&args.transports, payload, &pacings, acc);
        add_ratios(&mut block);
        sort_rows(&mut block, &pacings, &args.transports);
        results.extend(block);
    }
    let elapsed = started.elapsed().as_secs_f64();
    println!(
        "ipc-bench: {} | {} cores | kernel {} | load {} | {:.0} s{}",
        machine["cpu"].as_str().unwrap_or(""),
        machine["cores"],
        machine["kernel"].as_str().unwrap_or(""),
        machine["loadavg_start"].as_str().unwrap_or(""),
        elapsed,
        if sched.as_object().is_some_and(|m| !m.is_empty()) {
            format!(" | sched {sched} (pong cpu {:?})", args.pong_cpu)
        } else {
            String::new()
        }
    );
    print_table(&results);
    if let Some(path) = &args.json {
        write_json(path, &args, machine, sched, elapsed, &results)?;
    }
    let failed = results.iter().filter(|r| r.get("error").is_some()).count();
    if failed > 0 {
        bail!("{failed} case(s) failed");
    }
    Ok(())
}

/// The pacings and their round trips per case: back-to-back (unless
/// `--no-b2b`), then every rate for `--paced-secs` (between 50 and
/// `--n-paced-max` round trips).
fn pacings(args: &Args) -> Vec<(Pacing, usize)> {
    let mut pacings: Vec<(Pacing, usize)> = Vec::new();
    if !args.no_b2b {
        pacings.push((Pacing::BackToBack, args.n_b2b));
    }
    for &r in &args.rates {
        let n = ((f64::from(r) * args.paced_secs) as usize).clamp(50, args.n_paced_max.max(50));
        pacings.push((Pacing::Hz(r), n));
    }
    pacings
}

/// Every transport at one payload, in rounds. Rounds, with the transport order
/// rotated each round, spread slow drifts of the background load over all
/// transports instead of biasing whichever ran last. A transport that fails is
/// not run again.
fn run_rounds(
    args: &Args,
    payload: PayloadKind,
    pacings: &[(Pacing, usize)],
) -> Vec<TransportResult> {
    let rounds = args.rounds.max(1);
    let per_round: Vec<(Pacing, usize)> = pacings
        .iter()
        .map(|&(p, n)| (p, n.div_ceil(rounds)))
        .collect();
    let nt = args.transports.len();
    let mut acc: Vec<TransportResult> = (0..nt)
        .map(|_| {
            Ok(pacings
                .iter()
                .map(|&(p, _)| (p, Samples::default()))
                .collect())
        })
        .collect();
    for round in 0..rounds {
        for j in 0..nt {
            let i = (j + round) % nt;
            let transport = args.transports[i];
            let Ok(sofar) = &mut acc[i] else { continue };
            match run_pair(args, transport, payload, &per_round) {
                Ok(v) => {
                    for ((_, a), (_, b)) in sofar.iter_mut().zip(v) {
                        a.merge(b);
                    }
                }
                Err(e) => {
                    eprintln!("ipc-bench: {} {}: {e:#}", transport.name(), payload.name());
                    acc[i] = Err(format!("{e:#}"));
                }
            }
        }
    }
    acc
}

/// One report row per transport and pacing at one payload: the case's
/// statistics, or its error.
fn payload_rows(
    transports: &[Transport],
    payload: PayloadKind,
    pacings: &[(Pacing, usize)],
    acc: Vec<TransportResult>,
) -> Vec<Value> {
    let mut block: Vec<Value> = Vec::new();
    for (&transport, res) in transports.iter().zip(acc) {
        let row = |pacing: Pacing| {
            json!({
                "transport": transport.name(),
                "ours": transport == Transport::IoxEvent,
                "payload": payload.name(),
                "bytes": payload.bytes(),
                "pacing": pacing.label(),
                "rate_hz": match pacing { Pacing::BackToBack => Value::Null, Pacing::Hz(r) => json!(r) },
            })
        };
        match res {
            Ok(v) => {
                for (pacing, s) in v {
                    let mut r = row(pacing);
                    if let (Value::Object(m), Value::Object(st)) = (&mut r, stats_json(&s)) {
                        m.extend(st);
                    }
                    block.push(r);
                }
            }
            Err(e) => {
                for &(pacing, _) in pacings {
                    let mut r = row(pacing);
                    r["error"] = json!(e);
                    block.push(r);
                }
            }
        }
    }
    block
}

/// Each row's percentiles divided by ours at the same payload and pacing
/// (`ratio_to_ours`; > 1 means ours is faster).
fn add_ratios(block: &mut [Value]) {
    let ours: Vec<Value> = block
        .iter()
        .filter(|r| r["ours"] == json!(true) && r.get("error").is_none())
        .cloned()
        .collect();
    for r in block.iter_mut() {
        if r.get("error").is_some() {
            continue;
        }
        if let Some(o) = ours.iter().find(|o| o["pacing"] == r["pacing"]) {
            let mut rat = json!({});
            for (k, _) in QS {
                let key = format!("{k}_us");
                if let (Some(a), Some(b)) = (r[&key].as_f64(), o[&key].as_f64())
                    && b > 0.0
                {
                    rat[k] = json!(a / b);
                }
            }
            r["ratio_to_ours"] = rat;
        }
    }
}

/// Orders the rows by pacing, then by transport, as given on the command line.
fn sort_rows(block: &mut [Value], pacings: &[(Pacing, usize)], transports: &[Transport]) {
    block.sort_by_key(|r| {
        let p = pacings
            .iter()
            .position(|(pc, _)| pc.label() == r["pacing"].as_str().unwrap_or(""))
            .unwrap_or(usize::MAX);
        let t = transports
            .iter()
            .position(|t| t.name() == r["transport"].as_str().unwrap_or(""))
            .unwrap_or(usize::MAX);
        (p, t)
    });
}

/// Writes the results with the machine and the settings as JSON to `path`.
fn write_json(
    path: &Path,
    args: &Args,
    machine: Value,
    sched: Value,
    elapsed: f64,
    results: &[Value],
) -> Result<()> {
    let doc = json!({
        "tool": "ipc-bench",
        "machine": machine,
        "settings": {
            "quick": args.quick,
            "n_b2b": args.n_b2b,
            "paced_secs": args.paced_secs,
            "n_paced_max": args.n_paced_max,
            "warmup": args.warmup,
            "case_secs": args.case_secs,
            "rounds": args.rounds,
            "reply_timeout_s": REPLY_TIMEOUT.as_secs_f64(),
            "ping_cpu": args.ping_cpu,
            "pong_cpu": args.pong_cpu,
            "fifo": args.fifo,
            "ping_sched": sched,
        },
        "elapsed_s": elapsed,
        "results": results,
    });
    std::fs::write(path, serde_json::to_string_pretty(&doc)?)
        .with_context(|| format!("write {}", path.display()))
}
