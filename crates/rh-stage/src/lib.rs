//! rh-stage (being written).
