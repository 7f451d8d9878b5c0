//! The robot in Foxglove: a driven run of the simulator as the messages the Foxglove app shows
//! with no set-up, recorded to an MCAP file ([`SceneRecorder`]) or served live over the
//! Foxglove WebSocket protocol ([`LiveScene`]).
//!
//! Why a crate of its own: robotics users look at robots in Foxglove (the viewer of ROS 2 bags
//! and MCAP); the launcher (`launcher eval --scene`, the learned policy driving), the expert
//! (`mpc-expert eval --scene`, the MPC driving, with its predicted trajectory) and the actor
//! (`launcher --live`, training as it happens) all show scenes, and the Foxglove SDK and its
//! protobuf schemas stay out of the simulator.
//!
//! Data in: the simulator's state after each step ([`navsim::Env`], through
//! [`navsim::EvalObserver`]). Data out: the channels of [`topics`], in the world frame
//! `world` and the robot's frame `robot`:
//!
//! | topic | schema | what |
//! |---|---|---|
//! | `/scene` | `foxglove.SceneUpdate` | arena walls, obstacles where they are now, the robot's body |
//! | `/tf` | `foxglove.FrameTransforms` | the robot's pose, `world` -> `robot` |
//! | `/lidar` | `foxglove.LaserScan` | the 20 ranges the observation holds, m, in `robot` |
//! | `/goal` | `foxglove.SceneUpdate` | the goal in force |
//! | `/mpc/plan` | `foxglove.SceneUpdate` | the MPC's predicted positions (only where an MPC drives) |
//! | `/outcomes` | `foxglove.Log` | each goal's outcome, when it ends |
//! | `/progress` | JSON ([`Progress`]) | live only: the actor's figures after each episode |
//!
//! A recording's log times are the simulator's clock (t = 0 at the evaluation's start), so the
//! same evaluation gives the same file; a live scene's are the wall clock.
//!
//! ```no_run
//! # fn main() -> Result<(), Box<dyn std::error::Error>> {
//! let scenario = navsim::Scenario::by_name_or_path("static")?;
//! let mut scene = foxglove_scene::SceneRecorder::create("static.mcap".as_ref(), &scenario)?;
//! let report = navsim::evaluate_observed(&scenario, 12345, &mut navsim::GoToGoal::default(), &mut scene);
//! scene.finish()?;
//! # Ok(()) }
//! ```

#![warn(missing_docs)]

mod channels;
pub mod live;
pub mod recorder;
pub mod scene;
pub mod topics;

pub use live::{LiveScene, Progress};
pub use recorder::{SceneError, SceneRecorder};
