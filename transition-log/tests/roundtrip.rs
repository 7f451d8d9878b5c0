//! Recording then reading back, checked with our reader and independently with the `mcap`
//! crate's own reader and the schema-driven decoder.

mod common;

use common::{metadata, small_chunks, transition, write_recording};
use shm_types::Transition;
use transition_log::schema::{SCHEMA_NAME, SCHEMA_TEXT, TOPIC};
use transition_log::schema_decoder::{MessageDefinition, Value};
use transition_log::{
    ChunkCompression, RecordOptions, TranscriptReader, TranscriptWriter, WriteError,
    next_free_segment,
};

#[test]
fn every_compression_round_trips_exactly() {
    let dir = tempfile::tempdir().unwrap();
    for compression in [
        ChunkCompression::Zstd,
        ChunkCompression::Lz4,
        ChunkCompression::None,
    ] {
        let path = dir.path().join(format!("{compression:?}.mcap"));
        let options = RecordOptions {
            compression,
            ..small_chunks()
        };
        write_recording(&path, 1000, &options);
        let mut reader = TranscriptReader::open(&path).unwrap();
        assert_eq!(reader.metadata(), Some(&metadata()));
        let got: Vec<Transition> = reader.by_ref().map(Result::unwrap).collect();
        let want: Vec<Transition> = (0..1000).map(transition).collect();
        assert_eq!(got, want, "{compression:?}");
        let report = reader.report();
        assert_eq!(report.messages, 1000);
        assert!(!report.recovered_from_truncated);
        assert_eq!(report.foreign_messages, 0);
    }
}

#[test]
fn timestamps_are_monotonic_and_recent() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("t.mcap");
    let before = transition_log::unix_now_ns();
    write_recording(&path, 500, &small_chunks());
    let after = transition_log::unix_now_ns();
    let mut reader = TranscriptReader::open(&path).unwrap();
    let mut last = 0;
    while let Some(s) = reader.next_stamped() {
        let s = s.unwrap();
        assert!(s.log_time_ns >= last, "log time went backwards");
        assert_eq!(s.publish_time_ns, s.log_time_ns);
        // Wall-clock anchored: within the test's run (1 s slack for clock granularity).
        assert!(s.log_time_ns + 1_000_000_000 >= before && s.log_time_ns <= after + 1_000_000_000);
        last = s.log_time_ns;
    }
}

#[test]
fn file_is_standard_chunked_mcap_with_run_metadata() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("std.mcap");
    write_recording(&path, 2000, &small_chunks());
    let bytes = std::fs::read(&path).unwrap();

    // The mcap crate's own reader, not ours.
    let messages: Vec<_> = mcap::MessageStream::new(&bytes)
        .unwrap()
        .collect::<Result<_, _>>()
        .unwrap();
    assert_eq!(messages.len(), 2000);
    let channel = &messages[0].channel;
    assert_eq!(channel.topic, TOPIC);
    assert_eq!(channel.message_encoding, "cdr");
    let schema = channel.schema.as_ref().unwrap();
    assert_eq!(schema.name, SCHEMA_NAME);
    assert_eq!(schema.encoding, "ros2msg");
    assert_eq!(&schema.data[..], SCHEMA_TEXT.as_bytes());
    assert!(
        messages
            .iter()
            .enumerate()
            .all(|(i, m)| m.sequence == i as u32)
    );

    let summary = mcap::Summary::read(&bytes).unwrap().expect("summary");
    assert!(
        summary.chunk_indexes.len() > 10,
        "small chunks: many of them"
    );
    let stats = summary.stats.as_ref().unwrap();
    assert_eq!(stats.message_count, 2000);
    assert_eq!(stats.metadata_count, 1);
    let index = &summary.metadata_indexes[0];
    assert_eq!(index.name, "mpcnav.run");
    let record = mcap::read::metadata(&bytes, index).unwrap();
    let map = &record.metadata;
    for (key, value) in [
        ("world", "static"),
        ("seed", "7"),
        ("algorithm", "sac"),
        ("eps0", "0.25"),
        ("schema_version", "1"),
        ("schema_name", SCHEMA_NAME),
        ("note", "integration test"),
    ] {
        assert_eq!(map.get(key).map(String::as_str), Some(value), "{key}");
    }
    assert_eq!(map["project_version"], env!("CARGO_PKG_VERSION"));
    assert!(map["created_utc"].ends_with('Z') && map["created_utc"].len() == 24);

    // Every chunk is zstd-compressed, and compression pays on these floats.
    let chunk_bytes: u64 = summary
        .chunk_indexes
        .iter()
        .map(|c| c.compressed_size)
        .sum();
    let raw_bytes: u64 = summary
        .chunk_indexes
        .iter()
        .map(|c| c.uncompressed_size)
        .sum();
    assert!(
        summary
            .chunk_indexes
            .iter()
            .all(|c| c.compression == "zstd")
    );
    assert!(chunk_bytes < raw_bytes / 2, "{chunk_bytes} of {raw_bytes}");
}

/// The values a schema-driven decoder must find for transition `t`, written from the field
/// list of the schema (not from our encoder).
fn expected_fields(t: &Transition) -> Vec<(String, Value)> {
    let floats = |v: &[f32]| Value::Array(v.iter().map(|&x| Value::Float(x as f64)).collect());
    vec![
        ("actor_id".into(), Value::UInt(t.actor_id as u64)),
        ("episode".into(), Value::UInt(t.episode)),
        ("step".into(), Value::UInt(t.step as u64)),
        ("observation".into(), floats(&t.observation)),
        ("action".into(), floats(&t.action)),
        ("reward".into(), Value::Float(t.reward as f64)),
        ("next_observation".into(), floats(&t.next_observation)),
        ("terminal".into(), Value::Bool(t.is_terminal())),
        ("truncated".into(), Value::Bool(t.is_truncated())),
        ("source".into(), Value::UInt(t.source as u64)),
        ("policy_version".into(), Value::UInt(t.policy_version)),
    ]
}

#[test]
fn schema_driven_decoder_agrees_with_the_encoder() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("dyn.mcap");
    write_recording(&path, 300, &small_chunks());
    let bytes = std::fs::read(&path).unwrap();
    let mut checked = 0;
    for (i, m) in mcap::MessageStream::new(&bytes).unwrap().enumerate() {
        let m = m.unwrap();
        // The definition comes from the file's own schema record.
        let text = std::str::from_utf8(&m.channel.schema.as_ref().unwrap().data).unwrap();
        let def = MessageDefinition::parse(text).unwrap();
        let values = def.decode(&m.data).unwrap();
        assert_eq!(
            values,
            expected_fields(&transition(i as u64)),
            "message {i}"
        );
        checked += 1;
    }
    assert_eq!(checked, 300);
}

#[test]
fn dropping_the_writer_finishes_the_file() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("drop.mcap");
    {
        let mut writer = TranscriptWriter::create(&path, &metadata()).unwrap();
        for i in 0..10 {
            writer.write(&transition(i)).unwrap();
        }
    }
    let bytes = std::fs::read(&path).unwrap();
    assert_eq!(&bytes[bytes.len() - 8..], mcap::MAGIC, "end magic written");
    let (got, report) = TranscriptReader::read_all(&path).unwrap();
    assert_eq!(got.len(), 10);
    assert!(!report.recovered_from_truncated);
}

#[test]
fn existing_files_are_kept_unless_overwrite_is_set() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("keep.mcap");
    write_recording(&path, 5, &RecordOptions::default());
    let err = TranscriptWriter::create(&path, &metadata()).unwrap_err();
    assert!(matches!(err, WriteError::Exists { .. }));
    assert!(err.to_string().contains("keep.mcap") && err.to_string().contains("overwrite"));
    let options = RecordOptions {
        overwrite: true,
        ..RecordOptions::default()
    };
    write_recording(&path, 3, &options);
    assert_eq!(TranscriptReader::read_all(&path).unwrap().0.len(), 3);
    let missing_dir = dir.path().join("no/such/dir/x.mcap");
    let err = TranscriptWriter::create(&missing_dir, &metadata()).unwrap_err();
    assert!(err.to_string().contains("no/such/dir"), "{err}");
}

#[test]
fn segments_continue_a_recording_without_overwriting_it() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("rec.mcap");
    assert_eq!(next_free_segment(&path), path);
    write_recording(&path, 5, &RecordOptions::default());
    let first = next_free_segment(&path);
    assert_eq!(first, dir.path().join("rec.1.mcap"));
    write_recording(&first, 3, &RecordOptions::default());
    assert_eq!(next_free_segment(&path), dir.path().join("rec.2.mcap"));
    assert_eq!(TranscriptReader::read_all(&path).unwrap().0.len(), 5);
    assert_eq!(TranscriptReader::read_all(&first).unwrap().0.len(), 3);
    let bare = dir.path().join("log");
    std::fs::write(&bare, b"").unwrap();
    assert_eq!(next_free_segment(&bare), dir.path().join("log.1"));
}

#[test]
fn empty_recording_opens_with_metadata_and_no_messages() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("empty.mcap");
    write_recording(&path, 0, &RecordOptions::default());
    let mut reader = TranscriptReader::open(&path).unwrap();
    assert_eq!(reader.metadata().unwrap().world, "static");
    assert!(reader.next().is_none());
    assert_eq!(reader.report().messages, 0);
}
