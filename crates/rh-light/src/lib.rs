//! rh-light (being written).
