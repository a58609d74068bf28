//! TODO: gp
