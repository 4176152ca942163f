//! Protocol steps as plain data.
