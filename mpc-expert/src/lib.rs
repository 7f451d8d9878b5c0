//! mpc-expert
pub mod config;
pub mod dynamics;
pub mod instance;
pub mod ocp;
pub mod planner;
pub mod qp;
pub mod server;
pub mod sqp;
