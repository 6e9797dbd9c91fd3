use std::process::ExitCode;

fn main() -> ExitCode {
    bench_rig::init_tracing();
    let cli = bench_rig::cli::help::parse();
    match bench_rig::run(cli) {
        Ok(code) => code,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::from(e.exit_code())
        }
    }
}
