//! Draws the [`Model`] and the [`Ui`]: header, safety gauges, mode history, strip charts,
//! rotors, fault log and the keys; the final summary once the run has ended.

use hil_harness::wire::{EscTelemetry, Mode, bridge_state, verdict_model_valid};
use ratatui::Frame;
use ratatui::layout::{Constraint, Layout, Rect};
use ratatui::style::{Color, Modifier, Style};
use ratatui::symbols::Marker;
use ratatui::text::{Line, Span};
use ratatui::widgets::{Axis, Block, Cell, Chart, Dataset, GraphType, Paragraph, Row, Table};
use serde_json::Value;

use super::keys::{HELP, Prompt, Ui};
use super::model::{Model, Origin, Phase, describe};

pub fn draw(f: &mut Frame, m: &Model, ui: &Ui) {
    let [header, body, keys] =
        Layout::vertical([Constraint::Length(5), Constraint::Fill(1), Constraint::Length(7)]).areas(f.area());
    draw_header(f, header, m);
    match &m.phase {
        Phase::Ended { summary, why } => draw_summary(f, body, m, summary.as_ref(), why),
        _ => {
            let [top, charts, bottom] =
                Layout::vertical([Constraint::Length(8), Constraint::Fill(1), Constraint::Length(11)]).areas(body);
            let [gauges, modes] = Layout::horizontal([Constraint::Fill(3), Constraint::Fill(2)]).areas(top);
            draw_gauges(f, gauges, m);
            draw_modes(f, modes, m);
            draw_charts(f, charts, m);
            let [rotors, faults] = Layout::horizontal([Constraint::Fill(1), Constraint::Fill(1)]).areas(bottom);
            draw_rotors(f, rotors, m, ui);
            draw_faults(f, faults, m);
        }
    }
    draw_keys(f, keys, m, ui);
}

fn dim() -> Style {
    Style::new().fg(Color::DarkGray)
}

fn mode_style(mode: Option<Mode>) -> Style {
    let c = match mode {
        Some(Mode::M1) => Color::Green,
        Some(Mode::M2) => Color::Yellow,
        Some(Mode::M3) => Color::LightRed,
        Some(Mode::Land) => Color::Red,
        None => Color::DarkGray,
    };
    Style::new().fg(c).add_modifier(Modifier::BOLD)
}

/// HH:MM:SS UTC now.
fn wall_clock() -> String {
    let s = bench_record::time::utc_now_ns() / 1_000_000_000 % 86_400;
    format!("{:02}:{:02}:{:02} UTC", s / 3600, s % 3600 / 60, s % 60)
}

fn draw_header(f: &mut Frame, area: Rect, m: &Model) {
    let i = &m.info;
    let clock = match i.clock {
        Some(c) => format!("{c:?}").to_lowercase(),
        None => "clock ?".into(),
    };
    let state = match &m.phase {
        Phase::Running => Span::styled("running", Style::new().fg(Color::Green)),
        Phase::Stopping => Span::styled("stopping (zero hold, closing the recording)", Style::new().fg(Color::Yellow)),
        Phase::Ended { .. } => Span::styled("ended", Style::new().fg(Color::Cyan)),
    };
    let rate = match m.rate() {
        Some((cps, rt)) => format!("{cps:.0} cycles/s, {rt:.2}× real time"),
        None => "rate –".into(),
    };
    let line1 = Line::from(vec![
        Span::raw(format!(
            "cycle {}/{}  t {:.3} s of {:.1}  {}  attached {:.1} s  {rate}  ",
            m.cycle(),
            i.cycles,
            m.t_sim_s(),
            i.duration_s(),
            wall_clock(),
            m.attached.elapsed().as_secs_f64()
        )),
        state,
    ]);
    let lat = match m.timing.latency_us() {
        Some((p50, p99, max, n)) => format!("p50 {p50:.1} µs  p99 {p99:.1} µs  max {max:.1} µs ({n} pairs)"),
        None => "–".into(),
    };
    let misses = match i.clock {
        Some(crate::roles::Clock::Realtime) => format!("{}", m.timing.deadline_misses),
        _ => "n/a (lockstep)".into(),
    };
    let line2 = Line::raw(format!("monitor path (verdict k − plant k) {lat}"));
    let line3 = Line::raw(format!(
        "late verdicts ≥ {}  deadline misses ≥ {misses}  samples lost by this console {} of {}",
        m.timing.late_verdicts,
        m.lost,
        m.lost + m.received
    ));
    let title = format!(" bench watch · run {} · {} · {clock} · {} rotors ", i.run_id, i.scenario, i.n_rotors);
    f.render_widget(Paragraph::new(vec![line1, line2, line3]).block(Block::bordered().title(title)), area);
}

/// A bar over σ ∈ [0, 1]: filled to σ, `│` at σ_th (s = 0) and `◆` at the lower bound.
fn sigma_bar(width: usize, sigma: f64, sigma_th: f64, sigma_lower: f64, safe: bool) -> Line<'static> {
    let at = |x: f64| ((x.clamp(0.0, 1.0) * width as f64).round() as usize).min(width.saturating_sub(1));
    let (th, lo) = (at(sigma_th), at(sigma_lower));
    let fill = if safe { Color::Green } else { Color::Red };
    let spans: Vec<Span> = (0..width)
        .map(|j| {
            let filled = (j as f64 + 0.5) / width as f64 <= sigma;
            if j == lo {
                Span::styled("◆", Style::new().fg(Color::Cyan))
            } else if j == th {
                Span::styled("│", Style::new().fg(Color::Yellow).add_modifier(Modifier::BOLD))
            } else if filled {
                Span::styled("█", Style::new().fg(fill))
            } else {
                Span::styled("░", dim())
            }
        })
        .collect();
    Line::from(spans)
}

fn draw_gauges(f: &mut Frame, area: Rect, m: &Model) {
    let block = Block::bordered().title(" safety s = (σ − σ_th)/(1 − σ_th)  │ σ_th  ◆ lower bound ");
    let inner = block.inner(area);
    f.render_widget(block, area);
    let mut lines = Vec::new();
    for i in 0..3 {
        let th = m.info.sigma_th[i];
        let Some(v) = m.verdict else {
            lines.push(Line::styled(format!("s{} –  (σ_th {th:.2})", i + 1), dim()));
            lines.push(Line::raw(""));
            continue;
        };
        let valid = v.valid & verdict_model_valid(i) != 0;
        let (s, lo, sigma) = (v.s[i], v.s_lower[i], v.sigma[i]);
        let verdict = match (valid, s >= 0.0) {
            (false, _) => Span::styled("invalid", Style::new().fg(Color::Magenta)),
            (true, true) => Span::styled("safe", Style::new().fg(Color::Green)),
            (true, false) => Span::styled("UNSAFE", Style::new().fg(Color::Red).add_modifier(Modifier::BOLD)),
        };
        lines.push(Line::from(vec![
            Span::styled(format!("s{} {s:+.3}", i + 1), Style::new().add_modifier(Modifier::BOLD)),
            Span::raw(format!("  lower {lo:+.3}  σ {sigma:.3}  σ_th {th:.2}  ")),
            verdict,
        ]));
        let sigma_lower = th + lo * (1.0 - th);
        lines.push(sigma_bar(inner.width as usize, sigma, th, sigma_lower, s >= 0.0));
    }
    f.render_widget(Paragraph::new(lines), inner);
}

fn draw_modes(f: &mut Frame, area: Rect, m: &Model) {
    let mode = m.mode();
    let since = m.switches.back().map_or(String::new(), |s| format!(" since t = {:.3} s", s.0));
    let mut lines = vec![Line::from(vec![
        Span::raw("mode "),
        Span::styled(mode.map_or("–", Mode::name), mode_style(mode)),
        Span::raw(since),
    ])];
    let room = area.height.saturating_sub(3) as usize;
    if m.switches.is_empty() {
        lines.push(Line::styled("no switch yet", dim()));
    }
    for (t, from, to) in m.switches.iter().skip(m.switches.len().saturating_sub(room)) {
        lines.push(Line::from(vec![
            Span::raw(format!("t = {t:7.3} s  {from} → ")),
            Span::styled(to.name(), mode_style(Some(*to))),
        ]));
    }
    f.render_widget(Paragraph::new(lines).block(Block::bordered().title(" mode and switches ")), area);
}

/// y bounds that hold every value with a margin, at least `min_span` wide.
fn bounds(values: impl Iterator<Item = f64>, min_span: f64) -> [f64; 2] {
    let (lo, hi) = values.filter(|v| v.is_finite()).fold((f64::MAX, f64::MIN), |(a, b), v| (a.min(v), b.max(v)));
    if lo > hi {
        return [-min_span / 2.0, min_span / 2.0];
    }
    let mid = (lo + hi) / 2.0;
    let half = ((hi - lo) * 0.55).max(min_span / 2.0);
    [mid - half, mid + half]
}

fn chart<'a>(title: String, sets: Vec<Dataset<'a>>, x: [f64; 2], y: [f64; 2]) -> Chart<'a> {
    let label = |v: f64| Span::raw(format!("{v:.1}"));
    Chart::new(sets)
        .block(Block::bordered().title(title))
        .x_axis(Axis::default().bounds(x).labels([label(x[0]), label(x[1])]).style(dim()))
        .y_axis(Axis::default().bounds(y).labels([label(y[0]), label(y[1])]).style(dim()))
}

fn set<'a>(name: &'static str, data: &'a [(f64, f64)], c: Color) -> Dataset<'a> {
    Dataset::default()
        .name(name)
        .data(data)
        .marker(Marker::Braille)
        .graph_type(GraphType::Line)
        .style(Style::new().fg(c))
}

fn draw_charts(f: &mut Frame, area: Rect, m: &Model) {
    let [alt, att, yaw] =
        Layout::horizontal([Constraint::Fill(1), Constraint::Fill(1), Constraint::Fill(1)]).areas(area);
    let t_end = m.trace.back().map_or(m.window_s, |p| p.t_s.max(m.window_s));
    let x = [t_end - m.window_s, t_end];
    let series = |g: &dyn Fn(&super::model::TracePoint) -> f64| -> Vec<(f64, f64)> {
        m.trace.iter().map(|p| (p.t_s, g(p))).collect()
    };
    let (h, roll, pitch, psi) = (
        series(&|p| p.altitude_m),
        series(&|p| p.euler_deg[0]),
        series(&|p| p.euler_deg[1]),
        series(&|p| p.euler_deg[2]),
    );
    let now = |v: Option<f64>, unit: &str| v.map_or(String::new(), |v| format!(" {v:.2}{unit}"));
    let last = m.trace.back();
    f.render_widget(
        chart(
            format!(" altitude m{} (last {} s) ", now(last.map(|p| p.altitude_m), ""), m.window_s),
            vec![set("h", &h, Color::Cyan)],
            x,
            bounds(h.iter().map(|p| p.1), 0.5),
        ),
        alt,
    );
    f.render_widget(
        chart(
            format!(" roll{} pitch{} ° ", now(last.map(|p| p.euler_deg[0]), ""), now(last.map(|p| p.euler_deg[1]), "")),
            vec![set("roll", &roll, Color::Green), set("pitch", &pitch, Color::Magenta)],
            x,
            bounds(roll.iter().chain(&pitch).map(|p| p.1), 2.0),
        ),
        att,
    );
    f.render_widget(
        chart(
            format!(" yaw °{} ", now(last.map(|p| p.euler_deg[2]), "")),
            vec![set("yaw", &psi, Color::Yellow)],
            x,
            bounds(psi.iter().map(|p| p.1), 10.0),
        ),
        yaw,
    );
}

/// A reading, or "n/a" where the ESC does not report it.
fn or_na(v: Option<f64>, width: usize, decimals: usize) -> String {
    match v {
        Some(v) => format!("{v:width$.decimals$}"),
        None => format!("{:>width$}", "n/a"),
    }
}

fn thrust_bar(frac: f64, width: usize) -> String {
    let n = ((frac.clamp(0.0, 1.0) * width as f64).round() as usize).min(width);
    format!("{}{}", "█".repeat(n), "·".repeat(width - n))
}

fn draw_rotors(f: &mut Frame, area: Rect, m: &Model, ui: &Ui) {
    let eta = m.efficiency();
    let esc = m.esc.filter(|_| m.info.can);
    let mut header = vec!["rotor", "cmd N", "act N", "actual/K", "η"];
    if esc.is_some() {
        header.extend(["rpm", "A", "K", "esc"]);
    }
    let rows = (0..m.info.n_rotors.min(hil_harness::MAX_ROTORS)).map(|r| {
        let (cmd, act) = m.plant.map_or((0.0, 0.0), |p| (p.f_cmd[r], p.f_actual[r]));
        let k = m.info.max_thrust_n.get(r).copied().unwrap_or(1.0).max(1e-9);
        let mut cells = vec![
            Cell::from(format!("{}{}", if ui.rotor == r + 1 { "▶" } else { " " }, r + 1)),
            Cell::from(format!("{cmd:6.2}")),
            Cell::from(format!("{act:6.2}")),
            Cell::from(thrust_bar(act / k, 10)),
            Cell::from(Span::styled(
                format!("{:.2}", eta[r]),
                if eta[r] < 1.0 { Style::new().fg(Color::Red) } else { Style::new() },
            )),
        ];
        if let Some(t) = esc {
            let online = t.online & (1 << r) != 0;
            cells.extend([
                Cell::from(or_na(EscTelemetry::reported(&t.rpm, t.rpm_reported, r), 6, 0)),
                Cell::from(or_na(EscTelemetry::reported(&t.current, t.current_reported, r), 5, 1)),
                Cell::from(or_na(EscTelemetry::reported(&t.temperature, t.temperature_reported, r), 5, 1)),
                Cell::from(Span::styled(
                    if online { "online" } else { "OFFLINE" },
                    if online { Style::new() } else { Style::new().fg(Color::Red) },
                )),
            ]);
        }
        let style = if ui.rotor == r + 1 { Style::new().add_modifier(Modifier::REVERSED) } else { Style::new() };
        Row::new(cells).style(style)
    });
    let mut widths = vec![
        Constraint::Length(5),
        Constraint::Length(6),
        Constraint::Length(6),
        Constraint::Length(10),
        Constraint::Length(4),
    ];
    if esc.is_some() {
        widths.extend([Constraint::Length(6), Constraint::Length(5), Constraint::Length(5), Constraint::Length(7)]);
    }
    let title = match esc {
        Some(t) => {
            let state = match t.bridge_state {
                bridge_state::DISARMED => "disarmed",
                bridge_state::ARMED => "armed",
                bridge_state::ZERO_HOLD => "zero hold",
                bridge_state::STOPPED => "STOPPED (interlock)",
                _ => "unknown",
            };
            format!(" rotors · CAN bridge {state} ")
        }
        None if m.info.can => " rotors · CAN: no telemetry yet ".into(),
        None => " rotors ".into(),
    };
    let table = Table::new(rows, widths).header(Row::new(header).style(dim())).block(Block::bordered().title(title));
    f.render_widget(table, area);
}

fn draw_faults(f: &mut Frame, area: Rect, m: &Model) {
    let rate = f64::from(m.info.rate_hz.max(1));
    let now = m.cycle();
    let room = area.height.saturating_sub(2) as usize;
    let lines: Vec<Line> = m
        .faults
        .iter()
        .skip(m.faults.len().saturating_sub(room))
        .map(|e| {
            let origin = match e.origin {
                Origin::Scenario => "scenario",
                Origin::Operator => "operator",
                Origin::Console => "console",
            };
            let applied = e.cycle <= now && m.plant.is_some();
            Line::from(vec![
                Span::raw(format!("{:7.3} s  cycle {:<6} ", e.cycle as f64 / rate, e.cycle)),
                Span::styled(describe(&e.kind), Style::new().add_modifier(Modifier::BOLD)),
                Span::raw(format!("  {origin}  ")),
                if applied {
                    Span::styled("applied", Style::new().fg(Color::Red))
                } else {
                    Span::styled("pending", Style::new().fg(Color::Yellow))
                },
            ])
        })
        .collect();
    let lines = if lines.is_empty() { vec![Line::styled("no faults", dim())] } else { lines };
    f.render_widget(Paragraph::new(lines).block(Block::bordered().title(" fault log ")), area);
}

fn draw_keys(f: &mut Frame, area: Rect, m: &Model, ui: &Ui) {
    let when = match ui.at_s {
        Some(t) => format!("next fault at t = {t:.3} s"),
        None => "next fault now".into(),
    };
    let mut lines: Vec<Line> = HELP.iter().map(|h| Line::raw(*h)).collect();
    let prompt = match &ui.prompt {
        Some(Prompt::Efficiency(t)) => Some(format!("efficiency of rotor {} (0 to 1), Enter applies, Esc cancels: {t}▏", ui.rotor)),
        Some(Prompt::Time(t)) => Some(format!("apply the next fault at sim time [s], Enter sets, Esc cancels: {t}▏")),
        Some(Prompt::Stop) => Some("stop the run (as Ctrl-C: zero hold, finalised recording)? y = stop, any other key = no".into()),
        Some(Prompt::Quit) => Some("the run goes on: s = stop it and wait for the summary, d = detach (leave it running), any other key = stay".into()),
        None => None,
    };
    lines.push(match (prompt, &ui.status) {
        (Some(p), _) => Line::styled(p, Style::new().fg(Color::Black).bg(Color::Yellow)),
        (None, Some((s, true))) => Line::styled(s.clone(), Style::new().fg(Color::Red)),
        (None, Some((s, false))) => Line::styled(s.clone(), Style::new().fg(Color::Cyan)),
        (None, None) if m.ended() => Line::styled("q quits", Style::new().fg(Color::Cyan)),
        (None, None) => Line::raw(""),
    });
    let title = format!(" keys · rotor {} selected · {when} ", ui.rotor);
    f.render_widget(Paragraph::new(lines).block(Block::bordered().title(title)), area);
}

fn draw_summary(f: &mut Frame, area: Rect, m: &Model, summary: Option<&Value>, why: &str) {
    let mut lines = vec![Line::styled(format!("the run ended: {why}"), Style::new().add_modifier(Modifier::BOLD))];
    let Some(v) = summary else {
        lines.push(Line::raw(format!("waiting for {} …", m.info.out.join("summary.json").display())));
        f.render_widget(Paragraph::new(lines).block(Block::bordered().title(" final summary ")), area);
        return;
    };
    let num = |v: &Value| v.as_f64().unwrap_or(f64::NAN);
    lines.push(Line::raw(format!(
        "ended: {}  cycles {}  wall {:.2} s  {:.2}× real time",
        v["ended"].as_str().unwrap_or("?"),
        v["cycles"],
        num(&v["wall_s"]),
        num(&v["realtime_factor"])
    )));
    let switches = v["mode_switches"].as_array().map_or_else(Vec::new, |a| {
        a.iter()
            .map(|w| {
                format!(
                    "t = {:.3} s {} → {}",
                    num(&w["t_s"]),
                    w["from"].as_str().unwrap_or("?"),
                    w["to"].as_str().unwrap_or("?")
                )
            })
            .collect()
    });
    lines.push(Line::raw(format!(
        "mode switches: {}",
        if switches.is_empty() { "none".into() } else { switches.join(", ") }
    )));
    let min_s = &v["min_s"];
    lines.push(Line::raw(format!(
        "min s: m1 {:.4}, m2 {:.4}, m3 {:.4}",
        num(&min_s[0]),
        num(&min_s[1]),
        num(&min_s[2])
    )));
    let state = if v["crashed"] == true {
        "CRASHED"
    } else if v["landed"] == true {
        "landed"
    } else {
        "airborne"
    };
    lines.push(Line::raw(format!(
        "final: altitude {:.3} m, tilt {:.2}°, {state}",
        num(&v["final"]["altitude_m"]),
        num(&v["final"]["tilt_deg"])
    )));
    let l = &v["latency"];
    lines.push(Line::raw(format!(
        "monitor path: p50 {:.1} µs, p99 {:.1} µs, p99.9 {:.1} µs, max {:.1} µs over {} cycles",
        num(&l["p50_us"]),
        num(&l["p99_us"]),
        num(&l["p999_us"]),
        num(&l["max_us"]),
        l["samples"]
    )));
    let t = &v["plant_timing"];
    if t.is_object() {
        lines.push(Line::raw(format!(
            "plant: {} late verdicts, {} deadline misses; faults applied: {}",
            t["late_verdicts"],
            t["deadline_misses"],
            t["faults_applied"].as_array().map_or_else(String::new, |a| a
                .iter()
                .map(|f| format!("{} at cycle {}", f[1].as_str().unwrap_or("?"), f[0]))
                .collect::<Vec<_>>()
                .join("; "))
        )));
    }
    let expect = v["expectations"].as_array().cloned().unwrap_or_default();
    let failed = expect.iter().filter(|e| e["passed"] != true).count();
    for e in &expect {
        let pass = e["passed"] == true;
        lines.push(Line::from(vec![
            Span::styled(
                if pass { "  [pass] " } else { "  [FAIL] " },
                Style::new().fg(if pass { Color::Green } else { Color::Red }),
            ),
            Span::raw(format!("{}: {}", e["name"].as_str().unwrap_or("?"), e["detail"].as_str().unwrap_or(""))),
        ]));
    }
    lines.push(Line::raw(format!("expectations: {} passed, {failed} failed", expect.len() - failed)));
    lines.push(Line::raw(format!("run folder: {}", m.info.out.display())));
    let p = Paragraph::new(lines).wrap(ratatui::widgets::Wrap { trim: false });
    f.render_widget(p.block(Block::bordered().title(" final summary (summary.json) ")), area);
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::live::watch::model::tests::info;
    use ratatui::Terminal;
    use ratatui::backend::TestBackend;

    fn screen(m: &Model, ui: &Ui, w: u16, h: u16) -> String {
        let mut t = Terminal::new(TestBackend::new(w, h)).expect("terminal");
        t.draw(|f| draw(f, m, ui)).expect("draw");
        let buf = t.backend().buffer().clone();
        (0..h).map(|y| (0..w).map(|x| buf[(x, y)].symbol().to_string()).collect::<String>() + "\n").collect()
    }

    #[test]
    fn every_panel_draws_at_any_size() {
        let mut m = Model::new(
            info(),
            &[(5000, hil_harness::config::scenario::FaultKind::Rotor { rotor: 2, efficiency: 0.0 })],
            10.0,
        )
        .expect("model");
        let ui = Ui::default();
        for (w, h) in [(160, 50), (80, 24), (20, 5), (1, 1)] {
            screen(&m, &ui, w, h);
        }
        let s = screen(&m, &ui, 160, 50);
        for want in ["bench watch", "s1", "mode", "altitude", "rotors", "fault log", "rotor 2 η 0.00", "s stop the run"]
        {
            assert!(s.contains(want), "no `{want}` in\n{s}");
        }
        // A CAN run adds the ESC columns and the bridge state.
        m.info.can = true;
        let mut tel = hil_harness::wire::EscTelemetry {
            online: 0b111101,
            bridge_state: bridge_state::ARMED,
            ..Default::default()
        };
        tel.set_status(0, 5230.0, 16.0, 2.5, f64::NAN);
        m.on_esc(&tel);
        let s = screen(&m, &ui, 160, 50);
        for want in ["rpm", "A", " K ", "5230", "OFFLINE", "CAN bridge armed"] {
            assert!(s.contains(want), "no `{want}` in\n{s}");
        }
        // Rotor 1 reports no temperature (NaN): n/a, never a number.
        let row = s.lines().find(|l| l.contains("5230")).unwrap_or_default();
        assert!(row.contains("2.5") && row.contains("n/a"), "{row}");
        m.end("completed");
        let s = screen(&m, &ui, 120, 40);
        assert!(s.contains("waiting for"), "{s}");
        m.phase = Phase::Ended {
            summary: Some(
                serde_json::json!({"ended": "completed", "mode_switches": [{"t_s": 5.137, "from": "M1", "to": "M2"}],
                "expectations": [{"name": "no_crash", "passed": true, "detail": "no crash"}]}),
            ),
            why: "completed".into(),
        };
        let s = screen(&m, &ui, 120, 40);
        assert!(s.contains("t = 5.137 s M1 → M2") && s.contains("[pass] no_crash"), "{s}");
    }
}
