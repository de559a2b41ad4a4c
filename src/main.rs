//! `camless`: one command, thin over the library crates. `main` only parses and calls `run`.

fn main() {
    println!("camless: being written");
}
