//! The `pacoh` command-line tool: see `pacoh --help`.

fn main() -> std::process::ExitCode {
    pacoh_host::cli::main()
}
