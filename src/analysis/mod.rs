//! TODO: analysis
