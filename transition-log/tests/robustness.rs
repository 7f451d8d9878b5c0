//! Cut-off, damaged and foreign files: recovered as far as possible, or refused with a
//! one-line error naming the file, never a panic.

mod common;

use std::collections::BTreeMap;
use std::path::Path;

use common::{small_chunks, transition, write_recording};
use shm_types::Transition;
use transition_log::schema::{SCHEMA_NAME, SCHEMA_TEXT};
use transition_log::{ReadError, ReadReport, TranscriptReader, cdr};

/// Everything a reader yields for `path`: the Ok transitions before the first error, the
/// error, and the report.
fn read(path: &Path) -> Result<(Vec<Transition>, Option<ReadError>, ReadReport), ReadError> {
    let mut reader = TranscriptReader::open(path)?;
    let mut got = Vec::new();
    let mut error = None;
    for item in reader.by_ref() {
        match item {
            Ok(t) => got.push(t),
            Err(e) => error = Some(e),
        }
    }
    Ok((got, error, reader.report().clone()))
}

/// `got` must be the first `got.len()` transitions of `want`; reports only the first mismatch
/// (a full dump of hundreds of transitions helps nobody).
fn assert_prefix(got: &[Transition], want: &[Transition], context: &str) {
    assert!(
        got.len() <= want.len(),
        "{context}: {} transitions, more than written",
        got.len()
    );
    if let Some(i) = (0..got.len()).find(|&i| got[i] != want[i]) {
        panic!(
            "{context}: transition {i} of {} differs: {:?} != {:?}",
            got.len(),
            got[i],
            want[i]
        );
    }
}

/// Every transition in `got` is bit-exact one of `want`, in order (chunk CRCs guarantee this
/// even in a damaged file; what damage may cost is whole chunks, and then an error follows).
fn assert_subsequence(got: &[Transition], want: &[Transition], context: &str) {
    let mut rest = want.iter();
    for (i, t) in got.iter().enumerate() {
        assert!(
            rest.any(|w| w == t),
            "{context}: transition {i} was never written: {t:?}"
        );
    }
}

fn assert_one_line_naming(err: &ReadError, name: &str) {
    let text = err.to_string();
    assert!(!text.contains('\n'), "multi-line error: {text}");
    assert!(text.contains(name), "error does not name {name}: {text}");
}

#[test]
fn truncation_at_any_offset_keeps_exactly_the_complete_chunks() {
    let dir = tempfile::tempdir().unwrap();
    let full = dir.path().join("full.mcap");
    write_recording(&full, 600, &small_chunks());
    let bytes = std::fs::read(&full).unwrap();
    let want: Vec<Transition> = (0..600).map(transition).collect();

    // Independent ground truth: where each chunk ends and how many messages it holds, from
    // the complete file's chunk index (the mcap crate's summary reader).
    let summary = mcap::Summary::read(&bytes).unwrap().unwrap();
    let chunks: Vec<(u64, usize)> = summary
        .chunk_indexes
        .iter()
        .map(|c| {
            let count = summary.stream_chunk(&bytes, c).unwrap().count();
            (c.chunk_start_offset + c.chunk_length, count)
        })
        .collect();
    assert!(chunks.len() > 20);
    let first_message_chunk_end = chunks.iter().find(|c| c.1 > 0).unwrap().0;

    let mut offsets: Vec<u64> = (8..bytes.len() as u64).step_by(bytes.len() / 60).collect();
    for &(end, _) in &chunks {
        offsets.extend([end - 1, end, end + 1]);
    }
    offsets.extend((1..9).map(|k| bytes.len() as u64 - k));
    let mut last_count = 0;
    offsets.sort_unstable();
    for offset in offsets {
        let cut = dir.path().join(format!("cut-{offset}.mcap"));
        std::fs::write(&cut, &bytes[..offset as usize]).unwrap();
        let expected: usize = chunks
            .iter()
            .filter(|(end, _)| *end <= offset)
            .map(|(_, n)| n)
            .sum();
        match read(&cut) {
            Ok((got, error, report)) => {
                assert!(error.is_none(), "offset {offset}: {error:?}");
                assert_eq!(got.len(), expected, "offset {offset}");
                assert_prefix(&got, &want, &format!("cut at {offset}"));
                assert!(report.recovered_from_truncated, "offset {offset}");
                assert!(report.truncation_detail.is_some());
                assert_eq!(report.messages, expected as u64);
                assert!(got.len() >= last_count);
                last_count = got.len();
            }
            Err(e) => {
                // Only a file cut before its first chunk of messages may be unidentifiable.
                assert!(offset < first_message_chunk_end, "offset {offset}: {e}");
                assert!(
                    matches!(
                        e,
                        ReadError::NotTransitions {
                            truncated: true,
                            ..
                        }
                    ),
                    "{e}"
                );
                assert_one_line_naming(&e, &format!("cut-{offset}.mcap"));
            }
        }
    }
    assert_eq!(
        last_count, 600,
        "a file missing only its end magic keeps everything"
    );
}

#[test]
fn files_shorter_than_the_magic_or_not_mcap_are_refused() {
    let dir = tempfile::tempdir().unwrap();
    let cases: [(&str, &[u8], &str); 4] = [
        ("empty.mcap", b"", "empty"),
        (
            "short.mcap",
            &mcap::MAGIC[..5],
            "shorter than the MCAP magic",
        ),
        (
            "text.mcap",
            b"episode,step,reward\n0,0,0\n",
            "not the MCAP magic",
        ),
        ("zeros.mcap", &[0u8; 4096], "not the MCAP magic"),
    ];
    for (name, content, detail) in cases {
        let path = dir.path().join(name);
        std::fs::write(&path, content).unwrap();
        let err = TranscriptReader::open(&path).unwrap_err();
        assert!(matches!(err, ReadError::NotMcap { .. }), "{err}");
        assert!(err.to_string().contains(detail), "{err}");
        assert_one_line_naming(&err, name);
    }
    let err = TranscriptReader::open(dir.path().join("missing.mcap")).unwrap_err();
    assert!(matches!(err, ReadError::Io { .. }));
    assert_one_line_naming(&err, "missing.mcap");
}

#[test]
fn damage_in_a_finished_file_ends_in_an_error_and_never_alters_data() {
    let dir = tempfile::tempdir().unwrap();
    let full = dir.path().join("full.mcap");
    write_recording(&full, 300, &small_chunks());
    let bytes = std::fs::read(&full).unwrap();
    let want: Vec<Transition> = (0..300).map(transition).collect();
    let path = dir.path().join("damaged.mcap");
    let stride = (bytes.len() / 600).max(1);
    let (mut errors, mut total) = (0, 0);
    for pos in (0..bytes.len()).step_by(stride) {
        let mut damaged = bytes.clone();
        damaged[pos] ^= 0x5a;
        std::fs::write(&path, &damaged).unwrap();
        total += 1;
        match read(&path) {
            Err(e) => {
                assert_one_line_naming(&e, "damaged.mcap");
                errors += 1;
            }
            Ok((got, error, report)) => {
                let context = format!("damaged byte {pos} of {}", bytes.len());
                assert_subsequence(&got, &want, &context);
                match error {
                    Some(e) => {
                        assert_one_line_naming(&e, "damaged.mcap");
                        errors += 1;
                    }
                    // Only a damaged end magic turns a finished file into a cut-off one,
                    // which then still reads completely.
                    None => {
                        assert!(pos >= bytes.len() - 8, "byte {pos}: damage went unnoticed");
                        assert_eq!(got.len(), 300);
                        assert!(report.recovered_from_truncated);
                    }
                }
            }
        }
    }
    assert!(errors > total * 9 / 10, "{errors} of {total}");
}

/// A hand-made MCAP file, written with the `mcap` crate directly.
fn write_mcap(path: &Path, schema: (&str, &str, &str), encoding: &str, messages: &[Vec<u8>]) {
    let file = std::io::BufWriter::new(std::fs::File::create(path).unwrap());
    let mut w = mcap::Writer::new(file).unwrap();
    let schema_id = w
        .add_schema(schema.0, schema.1, schema.2.as_bytes())
        .unwrap();
    let channel = w
        .add_channel(schema_id, "/t", encoding, &BTreeMap::new())
        .unwrap();
    for (i, data) in messages.iter().enumerate() {
        let header = mcap::records::MessageHeader {
            channel_id: channel,
            sequence: i as u32,
            log_time: i as u64,
            publish_time: i as u64,
        };
        w.write_to_known_channel(&header, data).unwrap();
    }
    w.finish().unwrap();
}

#[test]
fn foreign_schemas_and_encodings_are_refused_with_the_reason() {
    let dir = tempfile::tempdir().unwrap();
    let good = cdr::encode(&transition(1));
    let cases = [
        (
            "string.mcap",
            ("std_msgs/msg/String", "ros2msg", "string data"),
            "cdr",
            "std_msgs/msg/String",
        ),
        (
            "v0.mcap",
            (
                SCHEMA_NAME,
                "ros2msg",
                &*SCHEMA_TEXT.replace("uint32 step", "uint64 step"),
            ),
            "cdr",
            "\"uint64 step\"",
        ),
        (
            "jsonschema.mcap",
            (SCHEMA_NAME, "jsonschema", "{}"),
            "json",
            "schema encoding is \"jsonschema\"",
        ),
        (
            "json.mcap",
            (SCHEMA_NAME, "ros2msg", SCHEMA_TEXT),
            "json",
            "message encoding of channel is \"json\"",
        ),
    ];
    for (name, schema, encoding, detail) in cases {
        let path = dir.path().join(name);
        write_mcap(&path, schema, encoding, std::slice::from_ref(&good));
        let err = TranscriptReader::open(&path).unwrap_err();
        assert!(err.to_string().contains(detail), "{name}: {err}");
        assert_one_line_naming(&err, name);
    }
}

#[test]
fn an_undecodable_message_ends_iteration_with_its_index() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("garbage.mcap");
    let good = cdr::encode(&transition(0));
    write_mcap(
        &path,
        (SCHEMA_NAME, "ros2msg", SCHEMA_TEXT),
        "cdr",
        &[good.clone(), good[..100].to_vec(), good],
    );
    let (got, error, _) = read(&path).unwrap();
    assert_eq!(got, [transition(0)]);
    let err = error.expect("second message is cut");
    assert!(
        matches!(err, ReadError::BadMessage { index: 1, .. }),
        "{err}"
    );
    assert!(err.to_string().contains("observation"), "{err}");
    assert_one_line_naming(&err, "garbage.mcap");
}

#[test]
fn other_channels_beside_ours_are_skipped_and_counted() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("mixed.mcap");
    let file = std::io::BufWriter::new(std::fs::File::create(&path).unwrap());
    let mut w = mcap::Writer::new(file).unwrap();
    let other = w
        .add_schema("std_msgs/msg/String", "ros2msg", b"string data")
        .unwrap();
    let ours = w
        .add_schema(SCHEMA_NAME, "ros2msg", SCHEMA_TEXT.as_bytes())
        .unwrap();
    let chatter = w
        .add_channel(other, "/chatter", "cdr", &BTreeMap::new())
        .unwrap();
    let transitions = w
        .add_channel(ours, "/elsewhere", "cdr", &BTreeMap::new())
        .unwrap();
    for i in 0..20u64 {
        let (channel_id, data) = if i % 2 == 0 {
            (chatter, vec![0, 1, 0, 0, 1, 0, 0, 0, 0])
        } else {
            (transitions, cdr::encode(&transition(i)))
        };
        let header = mcap::records::MessageHeader {
            channel_id,
            sequence: i as u32,
            log_time: i,
            publish_time: i,
        };
        w.write_to_known_channel(&header, &data).unwrap();
    }
    w.finish().unwrap();
    drop(w);
    let (got, error, report) = read(&path).unwrap();
    assert!(error.is_none());
    let want: Vec<_> = (0..20).filter(|i| i % 2 == 1).map(transition).collect();
    assert_eq!(got, want);
    assert_eq!(report.foreign_messages, 10);
    assert!(TranscriptReader::open(&path).unwrap().metadata().is_none());
}
