//! The phase detector: gaseous region from the absolute difference of two camera frames.
