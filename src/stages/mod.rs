//! TODO: stages
