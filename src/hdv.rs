//! TODO: the simulated human (SPEC sec. 3)
