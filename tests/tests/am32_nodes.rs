//! The node tools against firmware we did not write: AM32's SITL with a fresh EEPROM (node ID
//! 0, so it asks for one) on `mcast:0:lo` inside a network namespace of the test's own.
//! `bench can nodes` allocates it a node ID and lists it by name and unique ID; `bench can
//! param` reads ESC_INDEX, writes TELEM_RATE, saves; `bench can restart` restarts it, and the
//! value is read back after the reboot.

use std::path::Path;
use std::process::Output;
use std::time::{Duration, Instant};

use hil_tests::am32::{self, Am32Esc, EscOptions};
use hil_tests::netns::NetNs;
use hil_tests::{TempDir, bench_exe};

const BUS: &str = "mcast:0:lo";
/// What this 2-core VM holds (about 0.22×); every time-out the bench applies is scaled by it.
const SPEEDUP: &str = "0.25";

fn node_tool(ns: &NetNs, dir: &Path, args: &[&str]) -> Output {
    let table = dir.join("dna.json");
    let mut c = ns.command(bench_exe());
    c.args(["can"]).args(args).args(["--iface", BUS, "--esc-speed", SPEEDUP, "--dna-table"]).arg(&table);
    c.output().expect("bench runs")
}

use hil_tests::output_text as text;

/// Runs the tool until it succeeds and `ok` holds of its output (a rebooting ESC misses some
/// requests), for at most `within`.
fn until_ok(ns: &NetNs, dir: &Path, args: &[&str], within: Duration, ok: impl Fn(&Output) -> bool) -> Output {
    let start = Instant::now();
    loop {
        let o = node_tool(ns, dir, args);
        if o.status.success() && ok(&o) {
            return o;
        }
        assert!(start.elapsed() < within, "bench can {args:?} did not succeed within {within:?}; last:\n{}", text(&o));
    }
}

fn param_value(o: &Output) -> serde_json::Value {
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).expect("param --json prints JSON");
    v[0]["value"].clone()
}

#[test]
fn am32_is_allocated_listed_and_its_parameters_saved_across_a_restart() {
    let Some(ns) = NetNs::new() else { return };
    let Some(elf) = am32::build() else { return };
    let dir = TempDir::new("am32-nodes");
    let mut esc = Am32Esc::start(&ns, &elf, dir.path(), 0, &EscOptions { node_id: None, speedup: Some(0.25) });
    let uid = am32::unique_id("esc0").iter().map(|b| format!("{b:02x}")).collect::<String>();

    // Allocation and GetNodeInfo: the row with AM32's own unique ID and name.
    let listed = until_ok(&ns, dir.path(), &["nodes", "--json", "--listen-s", "4"], Duration::from_secs(240), |o| {
        String::from_utf8_lossy(&o.stdout).contains(&uid)
    });
    let rows: serde_json::Value = serde_json::from_slice(&listed.stdout).expect("nodes --json prints JSON");
    let row =
        rows.as_array().expect("rows").iter().find(|r| r["unique_id"] == uid.as_str()).expect("AM32's row").clone();
    let node = row["node_id"].as_u64().expect("node id");
    assert!((1..=125).contains(&node), "{row}");
    assert!(row["name"].as_str().is_some_and(|n| n.starts_with("org.am32")), "{row}");
    let table = std::fs::read_to_string(dir.path().join("dna.json")).expect("the DNA table is kept");
    assert!(table.contains(&uid), "{table}");
    let id = node.to_string();

    // Read, write, save.
    let index = until_ok(&ns, dir.path(), &["param", &id, "ESC_INDEX", "--json"], Duration::from_secs(120), |_| true);
    assert_eq!(param_value(&index), 0, "{}", text(&index));
    let set = until_ok(
        &ns,
        dir.path(),
        &["param", &id, "TELEM_RATE", "50", "--save", "--json"],
        Duration::from_secs(120),
        |o| String::from_utf8_lossy(&o.stderr).contains("parameters saved"),
    );
    assert_eq!(param_value(&set), 50, "{}", text(&set));

    // Restart; after the reboot it asks for its ID again and gets the same one from the table.
    until_ok(&ns, dir.path(), &["restart", &id], Duration::from_secs(120), |o| {
        String::from_utf8_lossy(&o.stdout).contains("restarting")
    });
    let back = until_ok(&ns, dir.path(), &["param", &id, "TELEM_RATE", "--json"], Duration::from_secs(240), |_| true);
    assert_eq!(param_value(&back), 50, "TELEM_RATE after the restart:\n{}", text(&back));
    assert!(esc.running(), "AM32 exited:\n{}", esc.log());
}
