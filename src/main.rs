//! The `relume` binary: the command line lives in `cli/`, one module per
//! command; this only reports its error and sets the exit status.

mod cli;

fn main() {
    if let Err(e) = cli::main() {
        eprintln!("error: {}", cli::describe(&e));
        std::process::exit(1);
    }
}
