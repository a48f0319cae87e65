//! Rebuilds when a migration is added: `sqlx::migrate!` embeds the folder at compile time,
//! and without this a new .sql file would silently be left out of the binary.
fn main() {
    println!("cargo:rerun-if-changed=migrations");
}
