//! The tests' third-party Cyphal peer on a capture: tests/python/cyphal_decode.py (pycyphal's
//! own parser, reassembler and DSDL), and whether pycyphal is there at all.

use std::path::Path;
use std::process::Command;

use serde_json::Value;

/// Whether `python3 -c "import pycyphal"` works; otherwise a [`hil_harness::testkit::skip`].
pub fn available() -> bool {
    let probe = Command::new("python3").args(["-c", "import pycyphal"]).output();
    let ok = probe.is_ok_and(|o| o.status.success());
    if !ok {
        hil_harness::testkit::skip(
            "python3 with pycyphal is missing (tools/test installs tools/py-requirements.txt into target/py-venv)",
        );
    }
    ok
}

/// pycyphal's decode of `capture` with `types` ({"subject:N": "full.Type.1.0"}): every line it
/// printed, the summary last. Its candump parser takes only interface names, so the SITL bus
/// `mcast:0:lo` is named `mcast0` in a copy beside the capture. `must_succeed`: exit 0 (every
/// transfer decoded) is asserted, with the first failed transfers in the message.
pub fn decode(capture: &Path, types: &Value, must_succeed: bool) -> Vec<Value> {
    let renamed = capture.with_extension("renamed.log");
    let log = std::fs::read_to_string(capture).expect("capture");
    std::fs::write(&renamed, log.replace(" mcast:0:lo ", " mcast0 ")).expect("copy");
    let o = Command::new("python3")
        .arg(crate::repo().join("tests/python/cyphal_decode.py"))
        .arg(&renamed)
        .args(["--types", &types.to_string()])
        .output()
        .expect("python3 runs");
    let lines: Vec<Value> =
        String::from_utf8_lossy(&o.stdout).lines().filter_map(|l| serde_json::from_str(l).ok()).collect();
    if must_succeed {
        let bad: Vec<&Value> = lines.iter().filter(|l| l["error"].is_string()).take(5).collect();
        assert!(o.status.success(), "pycyphal: {bad:?}\n{}", String::from_utf8_lossy(&o.stderr));
    }
    lines
}

/// The types of the default plan's group subjects and of drives 0..`drives`.
pub fn plan_types(drives: u16) -> Value {
    let mut t = serde_json::json!({
        "subject:1100": "reg.udral.service.actuator.common.sp.Vector31.0.1",
        "subject:1101": "reg.udral.service.common.Readiness.0.1",
    });
    for i in 0..drives {
        let b = 1200 + 4 * i;
        t[format!("subject:{b}")] = "reg.udral.service.actuator.common.Feedback.0.1".into();
        t[format!("subject:{}", b + 1)] = "reg.udral.service.actuator.common.Status.0.1".into();
        t[format!("subject:{}", b + 2)] = "reg.udral.physics.electricity.PowerTs.0.1".into();
        t[format!("subject:{}", b + 3)] = "reg.udral.physics.dynamics.rotation.PlanarTs.0.1".into();
    }
    t
}
