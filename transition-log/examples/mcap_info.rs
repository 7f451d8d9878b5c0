//! Summarises a transition recording: metadata, counts, the first messages.
//!
//!     cargo run -p transition-log --example mcap_info -- FILE.mcap [--first N]
//!
//! Works on cut-off recordings too (says how much was recovered); prints a one-line error and
//! exits 1 for anything that is not a readable transition recording.

use std::collections::BTreeMap;
use std::process::ExitCode;

use shm_types::ActionSource;
use transition_log::{TranscriptReader, rfc3339_utc};

fn main() -> ExitCode {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let (path, first) = match args.as_slice() {
        [path] => (path.clone(), 3),
        [path, flag, n] if flag == "--first" => match n.parse() {
            Ok(n) => (path.clone(), n),
            Err(_) => return usage(),
        },
        _ => return usage(),
    };
    match info(&path, first) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::FAILURE
        }
    }
}

fn usage() -> ExitCode {
    eprintln!("usage: mcap_info FILE.mcap [--first N]");
    ExitCode::from(2)
}

fn info(path: &str, first: usize) -> Result<(), transition_log::ReadError> {
    let mut reader = TranscriptReader::open(path)?;
    println!("file: {path}");
    match reader.metadata_map() {
        Some(map) => {
            println!("run metadata (mpcnav.run):");
            for (k, v) in map {
                println!("  {k} = {v}");
            }
        }
        None => println!("run metadata: none (written by another tool?)"),
    }
    let mut sources: BTreeMap<&str, u64> = BTreeMap::new();
    let (mut terminal, mut truncated, mut goals) = (0u64, 0u64, 0u64);
    let mut span: Option<(u64, u64)> = None;
    let mut episodes = std::collections::BTreeSet::new();
    let mut shown = 0;
    while let Some(item) = reader.next_stamped() {
        let s = item?;
        let t = s.transition;
        *sources
            .entry(t.action_source().map_or("unknown", ActionSource::name))
            .or_default() += 1;
        terminal += t.is_terminal() as u64;
        truncated += t.is_truncated() as u64;
        goals += (t.reward > 0.0) as u64;
        episodes.insert((t.actor_id, t.episode));
        span = Some(span.map_or((s.log_time_ns, s.log_time_ns), |(a, b)| {
            (a.min(s.log_time_ns), b.max(s.log_time_ns))
        }));
        if shown < first {
            println!(
                "  #{shown}: actor {} episode {} step {} source {} action [{:.3}, {:.3}] reward {} terminal {} truncated {} policy v{}",
                t.actor_id,
                t.episode,
                t.step,
                t.action_source().map_or("?", ActionSource::name),
                t.action[0],
                t.action[1],
                t.reward,
                t.is_terminal(),
                t.is_truncated(),
                t.policy_version
            );
            shown += 1;
        }
    }
    let report = reader.report();
    println!(
        "transitions: {} in {} episodes ({} actor/episode pairs); goals {goals}, terminal {terminal}, truncated {truncated}",
        report.messages,
        episodes
            .iter()
            .map(|e| e.1)
            .collect::<std::collections::BTreeSet<_>>()
            .len(),
        episodes.len()
    );
    println!("by source: {sources:?}");
    if let Some((a, b)) = span {
        println!("log time: {} .. {}", rfc3339_utc(a), rfc3339_utc(b));
    }
    if report.foreign_messages > 0 {
        println!(
            "other channels: {} messages skipped",
            report.foreign_messages
        );
    }
    if report.recovered_from_truncated {
        println!(
            "NOTE: recording was not finished; recovered {} transitions up to its last complete chunk ({})",
            report.messages,
            report.truncation_detail.as_deref().unwrap_or("-")
        );
    }
    println!("file size: {} bytes", report.file_bytes);
    Ok(())
}
