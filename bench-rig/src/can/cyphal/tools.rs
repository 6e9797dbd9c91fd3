//! `bench can nodes`, `param` and `restart` with `--protocol cyphal`: the same commands on a
//! Cyphal bus, through GetInfo, the register API and ExecuteCommand.

use std::process::ExitCode;
use std::time::Duration;

use cyphal::node::{self as cnode, NodeInfo, command};
use cyphal::ports;
use cyphal::register::{self, Value};
use serde::Serialize;

use super::node_bus::CyphalBus;
use crate::can::io::CanBus;
use crate::can::node::tools::{NodeBusArgs, NodeRow, NodesArgs, ParamArgs, RestartArgs, print_nodes};
use crate::can::node::{RequestError, dna, terminal_safe};
use crate::exit::CliError;

fn fail(e: RequestError) -> CliError {
    anyhow::Error::from(e).into()
}

fn open(a: &NodeBusArgs) -> Result<CyphalBus, CliError> {
    let bus = CanBus::open(&a.iface, false).map_err(|e| CliError::usage(e.into()))?;
    let dna = match a.no_dna {
        true => None,
        false => {
            let path = a.dna_table.clone().unwrap_or_else(dna::default_table);
            Some(dna::Dna::open(&path, a.node_id, a.esc_speed).map_err(CliError::usage)?)
        }
    };
    CyphalBus::new(bus, a.node_id, dna).map_err(fail)
}

fn timeout(a: &NodeBusArgs) -> Duration {
    a.scaled(Duration::from_millis(a.timeout_ms))
}

pub fn nodes(args: &NodesArgs) -> Result<ExitCode, CliError> {
    let listen = args.listen()?;
    let mut nb = open(&args.bus)?;
    nb.listen(listen).map_err(fail)?;
    let ids: Vec<u8> = nb.nodes.keys().copied().filter(|&id| id != nb.local_id).collect();
    let mut rows = Vec::new();
    for id in ids {
        let info =
            nb.request(id, ports::GET_INFO, &[], timeout(&args.bus), 3).ok().and_then(|p| NodeInfo::decode(&p).ok());
        if let (Some(i), Some(d)) = (&info, nb.dna.as_mut()) {
            d.learn_cyphal(id, &i.unique_id, &String::from_utf8_lossy(&i.name));
        }
        let h = nb.nodes[&id].heartbeat;
        let v = |(a, b): (u8, u8)| format!("{a}.{b}");
        rows.push(NodeRow {
            node_id: id,
            name: info.as_ref().map(|i| terminal_safe(&String::from_utf8_lossy(&i.name))),
            software_version: info.as_ref().map(|i| v(i.software_version)),
            hardware_version: info.as_ref().map(|i| v(i.hardware_version)),
            unique_id: info.as_ref().map(|i| dna::hex(&i.unique_id)),
            health: cnode::Heartbeat::health_name(h.health),
            mode: cnode::Heartbeat::mode_name(h.mode),
            uptime_s: h.uptime_s,
            esc_index: None,
        });
    }
    print_nodes(&rows, args.bus.json)?;
    Ok(ExitCode::SUCCESS)
}

#[derive(Debug, Serialize)]
struct RegisterRow {
    index: Option<u16>,
    name: String,
    kind: String,
    value: String,
    mutable: bool,
    persistent: bool,
}

fn access(nb: &mut CyphalBus, a: &ParamArgs, name: &str, v: &Value) -> Result<register::Access, CliError> {
    let req = register::access_request(name, v).map_err(|e| CliError::usage(anyhow::anyhow!("{name}: {e}")))?;
    let p = nb.request(a.node, ports::REGISTER_ACCESS, &req, timeout(&a.bus), 3).map_err(fail)?;
    register::decode_access(&p).map_err(|e| anyhow::anyhow!("node {}: {e}", a.node).into())
}

fn row(index: Option<u16>, name: &str, r: &register::Access) -> RegisterRow {
    RegisterRow {
        index,
        name: terminal_safe(name),
        kind: r.value.kind(),
        value: terminal_safe(&r.value.to_string()),
        mutable: r.mutable,
        persistent: r.persistent,
    }
}

/// Registers: all listed, one read, or one written (as the register's own kind); `--save`
/// is ExecuteCommand STORE_PERSISTENT_STATES.
pub fn param(a: &ParamArgs) -> Result<ExitCode, CliError> {
    let mut nb = open(&a.bus)?;
    let mut rows = Vec::new();
    let mut code = ExitCode::SUCCESS;
    match (&a.name, &a.value) {
        (None, _) => {
            for index in 0..1024u16 {
                let p = nb.request(a.node, ports::REGISTER_LIST, &register::list_request(index), timeout(&a.bus), 3);
                let name =
                    register::decode_list(&p.map_err(fail)?).map_err(|e| anyhow::anyhow!("node {}: {e}", a.node))?;
                if name.is_empty() {
                    break;
                }
                let name = String::from_utf8_lossy(&name).into_owned();
                let r = access(&mut nb, a, &name, &Value::Empty)?;
                rows.push(row(Some(index), &name, &r));
            }
        }
        (Some(name), value) => {
            let r = access(&mut nb, a, name, &Value::Empty)?;
            if r.value == Value::Empty {
                return Err(CliError::usage(anyhow::anyhow!(
                    "node {} has no register {:?}",
                    a.node,
                    terminal_safe(name)
                )));
            }
            let r = match value {
                None => r,
                Some(text) => {
                    let v = r
                        .value
                        .parse_like(text)
                        .map_err(|e| CliError::usage(anyhow::anyhow!("{name} = {text:?}: {e}")))?;
                    let set = access(&mut nb, a, name, &v)?;
                    if set.value != v {
                        eprintln!(
                            "node {}: {name} is {} after writing {v} (the node refused it{})",
                            a.node,
                            set.value,
                            if set.mutable { "" } else { ": the register is not mutable" }
                        );
                        code = ExitCode::from(1);
                    }
                    set
                }
            };
            rows.push(row(None, name, &r));
        }
    }
    print_registers(&rows, a.bus.json)?;
    if a.save {
        match execute(&mut nb, &a.bus, a.node, command::STORE_PERSISTENT_STATES)? {
            0 => eprintln!("node {}: registers stored", a.node),
            s => {
                eprintln!("node {}: storing the registers failed: {}", a.node, said(s));
                code = ExitCode::from(1);
            }
        }
    }
    Ok(code)
}

/// ExecuteCommand `cmd`: the node's status (0 success).
fn execute(nb: &mut CyphalBus, bus: &NodeBusArgs, node: u8, cmd: u16) -> Result<u8, CliError> {
    let p = nb
        .request(node, ports::EXECUTE_COMMAND, &cnode::execute_command_request(cmd), timeout(bus), 3)
        .map_err(fail)?;
    cnode::decode_execute_command_response(&p).map_err(|e| anyhow::anyhow!("node {node}: {e}").into())
}

fn said(s: u8) -> String {
    format!("the node said {} ({s})", cnode::execute_status_name(s))
}

fn print_registers(rows: &[RegisterRow], json: bool) -> Result<(), CliError> {
    if json {
        println!("{}", serde_json::to_string_pretty(rows).map_err(anyhow::Error::from)?);
        return Ok(());
    }
    for r in rows {
        let index = r.index.map_or_else(String::new, |i| format!("{i:>3}  "));
        let flags = match (r.mutable, r.persistent) {
            (true, true) => "",
            (true, false) => ", not persistent",
            (false, true) => ", read-only",
            (false, false) => ", read-only, not persistent",
        };
        println!("{index}{} = {} ({}{flags})", r.name, r.value, r.kind);
    }
    Ok(())
}

/// ExecuteCommand RESTART: the node answers before it restarts (UDRAL drives and pycyphal do).
pub fn restart(a: &RestartArgs) -> Result<ExitCode, CliError> {
    let mut nb = open(&a.bus)?;
    match execute(&mut nb, &a.bus, a.node, command::RESTART)? {
        0 => {
            println!("node {}: restarting", a.node);
            Ok(ExitCode::SUCCESS)
        }
        s => {
            eprintln!("node {}: refused to restart: {}", a.node, said(s));
            Ok(ExitCode::from(1))
        }
    }
}
