//! The NMPC expert ("teacher") of MPC-guided SAC: given a robot pose, a goal and the known
//! obstacles, it solves the optimal control problem of docs/architecture.md (The NMPC expert)
//! and returns the first control.
//!
//! Data enters as a [`sqp::Problem`] (the requesting actor's world: arena, robot radius,
//! limits and control period; pose, goal, obstacles as rounded rectangles ([`obstacle`]) with
//! constant-velocity predictions, optionally the policy's action for the GPS deviation term) plus an initial
//! guess from a per-client [`sqp::WarmStart`]; it leaves as a [`sqp::Solution`] whose action is
//! always finite and within bounds, with a status (solved, iteration limit, failed). Three
//! front ends wrap this: [`instance`] (one JSON instance in, JSON out: `mpc-expert solve`),
//! [`server`] (iceoryx2 request-response service `<prefix>/mpcnav/expert/<id>`, the process
//! actors talk to) and [`eval`] (the MPC driving the `navsim` simulator over the 70-goal
//! protocol).
//!
//! The solver: multiple shooting with one RK4 step per interval ([`dynamics`], exact
//! sensitivities), Gauss-Newton SQP with an l1-merit line search ([`sqp`]) over a sparse QP
//! solved by one clarabel solver built once and refreshed in place ([`qp`]), tracking a
//! look-ahead point on a grid shortest path ([`planner`]) under a hard linearised clearance
//! constraint ([`ocp`]). Every tuning number is a field of [`config::MpcParams`]; every property
//! of the world comes with the request ([`expert_world`]).

#![warn(missing_docs)]
// The 3x3 / 3x2 matrix and per-stage block code indexes several arrays with one index; the
// iterator forms clippy suggests would hide which row meets which column.
#![allow(clippy::needless_range_loop)]

pub mod config;
pub mod dynamics;
pub mod eval;
pub mod expert_world;
pub mod instance;
pub mod obstacle;
pub mod ocp;
pub mod planner;
pub mod qp;
pub mod run_watch;
pub mod server;
pub mod sqp;
