//! The on-disk contract: schema name, encodings, topic and the ros2msg text of a transition.
//!
//! The schema text is what makes a recording self-describing: a reader with only the official
//! MCAP libraries and a ros2msg/CDR decoder (ROS 2 tools, Foxglove, Python `mcap-ros2-support`)
//! decodes every message from it. The field order below *is* the wire order; changing it, a
//! type or an array length bumps [`SCHEMA_VERSION`].

/// Schema record name, in the ROS 2 `package/msg/Type` form that ros2msg decoders expect.
pub const SCHEMA_NAME: &str = "mpcnav_msgs/msg/Transition";
/// Schema record encoding (MCAP well-known schema encoding).
pub const SCHEMA_ENCODING: &str = "ros2msg";
/// Channel message encoding (MCAP well-known message encoding: OMG CDR, XCDR1).
pub const MESSAGE_ENCODING: &str = "cdr";
/// Topic our writer records on. Readers accept any topic whose schema is ours.
pub const TOPIC: &str = "/mpcnav/transitions";
/// Version of [`SCHEMA_TEXT`]; also written into the run metadata record.
pub const SCHEMA_VERSION: u32 = 1;
/// Name of the MCAP Metadata record that describes the run.
pub const METADATA_NAME: &str = "mpcnav.run";

/// The ros2msg definition of one transition (schema version 1).
///
/// Constants (`SOURCE_*`) document the codes and take no space on the wire.
pub const SCHEMA_TEXT: &str = "\
# mpcnav transition, schema version 1: one environment step of one actor.
# observation / next_observation: 20 lidar ranges / 3.5 m (beam 0 along the heading,
# counter-clockwise), goal distance / 8.5 m, goal bearing / pi, nearest-return distance / 3.5 m,
# nearest-return bearing / pi. action: (v / 0.5 m/s, w / 0.785 rad/s), each in [-1, 1].
uint8 SOURCE_MPC=0
uint8 SOURCE_POLICY=1
uint8 SOURCE_REPLAY=2
uint32 actor_id
uint64 episode
uint32 step
float32[24] observation
float32[2] action
float32 reward
float32[24] next_observation
bool terminal
bool truncated
uint8 source
uint64 policy_version
";

/// Size of one encoded transition: 4-byte encapsulation header + 240 bytes of body.
pub const ENCODED_LEN: usize = 4 + 240;

/// The field definitions of a ros2msg text: comments, blank lines and constants (`TYPE
/// NAME=VALUE`, which take no space on the wire) dropped, runs of whitespace collapsed. Two
/// texts with equal field definitions describe the same wire format, whoever wrote them.
pub fn field_definitions(text: &str) -> Vec<String> {
    text.lines()
        .map(|line| match line.find('#') {
            Some(at) => &line[..at],
            None => line,
        })
        .filter(|line| !line.contains('='))
        .map(|line| line.split_whitespace().collect::<Vec<_>>().join(" "))
        .filter(|line| !line.is_empty())
        .collect()
}

/// Checks a schema text against [`SCHEMA_TEXT`]; on a mismatch says which line differs, so a
/// user sees at once whether the file is of another version or hand-written wrongly.
pub fn check_schema_text(text: &str) -> Result<(), String> {
    let ours = field_definitions(SCHEMA_TEXT);
    let theirs = field_definitions(text);
    for (i, (a, b)) in ours.iter().zip(&theirs).enumerate() {
        if a != b {
            return Err(format!(
                "schema field {} is {b:?}, schema version {SCHEMA_VERSION} has {a:?}",
                i + 1
            ));
        }
    }
    match theirs.len().cmp(&ours.len()) {
        std::cmp::Ordering::Equal => Ok(()),
        std::cmp::Ordering::Less => Err(format!(
            "schema ends after {} definitions, schema version {SCHEMA_VERSION} continues with {:?}",
            theirs.len(),
            ours[theirs.len()]
        )),
        std::cmp::Ordering::Greater => Err(format!(
            "schema has extra definition {:?} beyond schema version {SCHEMA_VERSION}",
            theirs[ours.len()]
        )),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reformatted_text_with_other_comments_matches() {
        let reformatted: String = SCHEMA_TEXT
            .lines()
            .filter(|l| !l.starts_with('#'))
            .map(|l| format!("  {}   # a comment\n\n", l.replace(' ', "\t ")))
            .collect();
        assert_eq!(check_schema_text(&reformatted), Ok(()));
    }

    #[test]
    fn constants_take_no_wire_space_and_may_be_left_out_or_differ() {
        let fields_only: String = SCHEMA_TEXT
            .lines()
            .filter(|l| !l.contains("SOURCE_"))
            .map(|l| format!("{l}\n"))
            .collect();
        assert_eq!(check_schema_text(&fields_only), Ok(()));
        // As the top-level README prints it: fields with trailing comments.
        let readme = "uint32 actor_id\nuint64 episode\nuint32 step\nfloat32[24] observation\n\
            float32[2] action  # normalised\nfloat32 reward\nfloat32[24] next_observation\n\
            bool terminal\nbool truncated\nuint8 source  # 0 MPC\nuint64 policy_version\n";
        assert_eq!(check_schema_text(readme), Ok(()));
        let spaced = SCHEMA_TEXT.replace("SOURCE_MPC=0", "SOURCE_MPC = 7");
        assert_eq!(check_schema_text(&spaced), Ok(()));
        // A field order change is still refused, with the field.
        let swapped =
            fields_only.replace("uint64 episode\nuint32 step", "uint32 step\nuint64 episode");
        let err = check_schema_text(&swapped).unwrap_err();
        assert!(err.contains("schema field 2 is \"uint32 step\""), "{err}");
    }

    #[test]
    fn changed_field_is_named() {
        let changed = SCHEMA_TEXT.replace("uint32 step", "uint64 step");
        let err = check_schema_text(&changed).unwrap_err();
        assert!(
            err.contains("\"uint64 step\"") && err.contains("\"uint32 step\""),
            "{err}"
        );
    }

    #[test]
    fn missing_and_extra_fields_are_named() {
        let short = SCHEMA_TEXT.replace("uint64 policy_version\n", "");
        assert!(
            check_schema_text(&short)
                .unwrap_err()
                .contains("policy_version")
        );
        let long = format!("{SCHEMA_TEXT}float32 extra\n");
        assert!(check_schema_text(&long).unwrap_err().contains("extra"));
    }
}
