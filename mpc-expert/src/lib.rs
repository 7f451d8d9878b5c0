//! mpc-expert
