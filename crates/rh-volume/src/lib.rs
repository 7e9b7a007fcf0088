//! rh-volume (being written).
