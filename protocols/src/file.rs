//! Protocol files (TOML) that users write; errors name the file, line and field.
