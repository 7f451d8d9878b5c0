//! The wire layout of every payload, pinned: a change here must bump the payload's version in
//! its `type_name`, and these numbers with it.

use std::mem::{align_of, size_of};

use shm_types::policy::ActorLayout;
use shm_types::*;

#[test]
fn payload_sizes_and_alignments_are_pinned() {
    // (type, size, align): sizes are sums of the fields plus explicit reserved padding, so
    // there is no compiler-inserted padding whose bytes could leak or differ between builds.
    assert_eq!(
        (size_of::<Transition>(), align_of::<Transition>()),
        (232, 8)
    );
    assert_eq!(
        (size_of::<ExpertObstacle>(), align_of::<ExpertObstacle>()),
        (36, 4)
    );
    assert_eq!(
        (size_of::<ExpertRequest>(), align_of::<ExpertRequest>()),
        (
            8 + 4 + 4 + 12 + 8 + 8 + 8 + 4 + 4 + 4 + 64 + 36 * MAX_EXPERT_OBSTACLES,
            8
        )
    );
    assert_eq!(
        (size_of::<ExpertWorld>(), align_of::<ExpertWorld>()),
        (8 * 8, 8)
    );
    assert_eq!(
        (size_of::<ExpertResponse>(), align_of::<ExpertResponse>()),
        (40, 8)
    );
    assert_eq!(
        (size_of::<WeightsHeader>(), align_of::<WeightsHeader>()),
        (40, 8)
    );
    assert_eq!(
        (size_of::<LearnerStatus>(), align_of::<LearnerStatus>()),
        (104 + 8 * REJECTION_REASONS, 8)
    );
    assert_eq!(
        (size_of::<EpisodeSummary>(), align_of::<EpisodeSummary>()),
        (64, 8)
    );
    assert_eq!(
        (size_of::<ControlMessage>(), align_of::<ControlMessage>()),
        (16, 8)
    );
}

#[test]
fn transition_fields_sum_to_its_size() {
    let fields = 4 * (2 * OBS_DIM + ACT_DIM + 1) + 4 + 8 + 4 + 4 + 8;
    assert_eq!(fields, size_of::<Transition>());
}

#[test]
fn dimensions_match_the_design() {
    assert_eq!(LIDAR_RAYS, 20);
    assert_eq!(OBS_DIM, 24);
    assert_eq!(ACT_DIM, 2);
}

#[test]
fn actor_layout_counts_every_parameter_once() {
    let layout = ActorLayout::v1();
    let expected = (24 * 256 + 256) + (256 * 256 + 256) + 2 * (256 * 2 + 2);
    assert_eq!(layout.param_count(), expected);
    let slots = layout.slots();
    for pair in slots.windows(2) {
        assert_eq!(pair[0].end(), pair[1].weight, "layers are contiguous");
    }
    assert_eq!(slots[0].weight, 0);
}

#[test]
fn type_names_carry_the_project_and_version() {
    use iceoryx2::prelude::ZeroCopySend;
    // SAFETY: type_name only returns the static string given to the derive.
    let names = unsafe {
        [
            (Transition::type_name(), "mpcnav.v1.Transition"),
            (ExpertWorld::type_name(), "mpcnav.v1.ExpertWorld"),
            // v2: the requesting actor's world travels with the request; v3: obstacles are
            // rounded boxes (ExpertObstacle v2) and a request carries 64.
            (ExpertRequest::type_name(), "mpcnav.v3.ExpertRequest"),
            (ExpertObstacle::type_name(), "mpcnav.v2.ExpertObstacle"),
            (ExpertResponse::type_name(), "mpcnav.v1.ExpertResponse"),
            (WeightsHeader::type_name(), "mpcnav.v1.WeightsHeader"),
            // v2: rejections by reason; v3: MPC transitions in the buffer, mean Q.
            (LearnerStatus::type_name(), "mpcnav.v4.LearnerStatus"),
            (EpisodeSummary::type_name(), "mpcnav.v1.EpisodeSummary"),
            (ControlMessage::type_name(), "mpcnav.v1.ControlMessage"),
        ]
    };
    for (name, pinned) in names {
        assert_eq!(name, pinned);
    }
}

#[test]
fn codes_round_trip_and_reject_unknown_values() {
    // Every one of the 256 codes against the list of values: a known code decodes to the value
    // that encodes to it, every other code is None, and names are distinct and lower case.
    fn check<T: Copy + PartialEq + std::fmt::Debug>(
        all: &[T],
        from_code: fn(u8) -> Option<T>,
        code: fn(T) -> u8,
        name: fn(T) -> &'static str,
        from_name: fn(&str) -> Option<T>,
    ) {
        for c in 0..=u8::MAX {
            match all.iter().find(|v| code(**v) == c) {
                Some(v) => assert_eq!(from_code(c), Some(*v)),
                None => assert_eq!(from_code(c), None, "code {c}"),
            }
        }
        for v in all {
            assert_eq!(from_name(name(*v)), Some(*v));
        }
        assert_eq!(from_name("no such name"), None);
        let names: std::collections::HashSet<_> = all.iter().map(|v| name(*v)).collect();
        assert_eq!(names.len(), all.len());
        assert!(
            names
                .iter()
                .all(|n| *n == n.to_lowercase() && !n.is_empty())
        );
    }
    check(
        ActionSource::ALL,
        ActionSource::from_code,
        ActionSource::code,
        ActionSource::name,
        ActionSource::from_name,
    );
    check(
        ExpertStatus::ALL,
        ExpertStatus::from_code,
        ExpertStatus::code,
        ExpertStatus::name,
        ExpertStatus::from_name,
    );
    check(
        EpisodeEnd::ALL,
        EpisodeEnd::from_code,
        EpisodeEnd::code,
        EpisodeEnd::name,
        EpisodeEnd::from_name,
    );
    // The codes are the contract: pinned here, not read from the macro.
    assert_eq!(
        [
            ActionSource::Mpc as u8,
            ActionSource::Policy as u8,
            ActionSource::Replay as u8
        ],
        [0, 1, 2]
    );
    assert_eq!(ActionSource::ALL.len(), 3);
    assert_eq!(ExpertStatus::ALL.len(), 4);
    assert_eq!(EpisodeEnd::ALL.len(), 4);
    assert_eq!(ExpertStatus::Rejected as u8, 3);
    assert_eq!(EpisodeEnd::Interrupted as u8, 3);
    let mut request = ExpertRequest::new(1, 0, world(), [0.0; 3], [1.0, 1.0]);
    request.obstacle_count = 1000; // corrupt count from a bad peer
    assert_eq!(request.obstacles().len(), MAX_EXPERT_OBSTACLES);
}

#[test]
fn prefixes_are_validated() {
    assert!(RunNamespace::new("mpcnav_ok-1_").is_ok());
    assert!(RunNamespace::new("").is_err());
    assert!(RunNamespace::new("has/slash").is_err());
    assert!(RunNamespace::new(&"x".repeat(41)).is_err());
    let a = RunNamespace::unique("t");
    let b = RunNamespace::unique("t");
    assert_ne!(a.prefix(), b.prefix());
}

fn world() -> ExpertWorld {
    ExpertWorld {
        arena_x_m: [-3.0, 3.0],
        arena_y_m: [-3.0, 3.0],
        robot_radius_m: 0.18,
        max_linear_mps: 0.5,
        max_angular_radps: 0.785,
        control_period_s: 0.2,
    }
}

#[test]
fn a_world_is_checked_field_by_field() {
    assert_eq!(world().validate(), Ok(()));
    type Spoil = fn(&mut ExpertWorld);
    let cases: [(Spoil, &str); 5] = [
        (|w| w.arena_x_m = [1.0, -1.0], "world.arena_x_m"),
        (|w| w.arena_y_m[0] = f64::NAN, "world.arena_y_m"),
        (|w| w.robot_radius_m = 3.5, "no free space"),
        (|w| w.max_linear_mps = 0.0, "world.max_linear_mps"),
        (
            |w| w.control_period_s = f64::INFINITY,
            "world.control_period_s",
        ),
    ];
    for (spoil, needle) in cases {
        let mut w = world();
        spoil(&mut w);
        let err = w.validate().unwrap_err();
        assert!(err.contains(needle), "{err}");
    }
    assert!(world().contains([3.0, -3.0]));
    assert!(!world().contains([3.01, 0.0]));
    assert!(!world().contains([f64::NAN, 0.0]));
}
