//! TODO: bo
