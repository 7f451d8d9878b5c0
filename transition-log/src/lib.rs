//! transition-log
