//! A campaign's outputs, all from its meta and the results in case order, so a merge of
//! shards writes the same bytes as one run: `campaign.csv`, `summary.json`, JUnit XML and
//! the failure matrix figure.

use std::collections::BTreeSet;
use std::io::Write;
use std::path::{Path, PathBuf};

use anyhow::Context;
use plotters::prelude::*;
use serde::{Deserialize, Serialize};

use crate::results::{CaseResult, Confusion, ThresholdScan, Verdict, confusion, threshold_scan};
use crate::spec::{CaseExpect, GroundTruth, Variant};

/// What the outputs say about the campaign itself (`campaign.json` in every folder).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Meta {
    pub campaign: String,
    pub base: String,
    pub description: String,
    pub engine: String,
    pub fingerprint: String,
    pub cases_total: usize,
    pub variants: Vec<Variant>,
    pub ground_truth: GroundTruth,
    pub expect: CaseExpect,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Counts {
    pub safe: u64,
    pub lost: u64,
    pub crashed: u64,
    pub expectations_failed: u64,
    pub errors: u64,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct CampaignSummary {
    #[serde(flatten)]
    pub meta: Meta,
    pub cases_done: usize,
    pub complete: bool,
    pub counts: Counts,
    pub confusion: Vec<Confusion>,
    /// Beyond the seed: the predicted sink's matrices (crate::companion).
    #[serde(default)]
    pub companion: Vec<crate::companion::CompanionConfusion>,
    pub thresholds: Vec<ThresholdScan>,
    pub cases: Vec<CaseResult>,
}

pub fn summarise(meta: &Meta, results: &[CaseResult]) -> CampaignSummary {
    let count = |f: &dyn Fn(&CaseResult) -> bool| results.iter().filter(|r| f(r)).count() as u64;
    CampaignSummary {
        meta: meta.clone(),
        cases_done: results.len(),
        complete: results.len() == meta.cases_total,
        counts: Counts {
            safe: count(&|r| !r.lost && r.verdict != Verdict::Error),
            lost: count(&|r| r.lost),
            crashed: count(&|r| r.crashed),
            expectations_failed: count(&|r| !r.failed.is_empty()),
            errors: count(&|r| r.verdict == Verdict::Error),
        },
        confusion: confusion(results),
        companion: crate::companion::confusion(results),
        thresholds: threshold_scan(results),
        cases: results.to_vec(),
    }
}

fn opt(v: Option<f64>) -> String {
    v.map_or(String::new(), |x| x.to_string())
}

fn csv_field(s: &str) -> String {
    if s.contains([',', '"', '\n']) { format!("\"{}\"", s.replace('"', "\"\"")) } else { s.to_string() }
}

pub const CSV_HEADER: &str = "case,key,variant,fly,rotors,efficiency,at_s,payload_kg,payload_offset_m,wind_mps,sensor,sensor_delay_cycles,observer,seed,outcome,lost,lost_because,crashed,said_safe,verdict,transient_beyond_bound,recovery_s,steady_altitude_error_m,steady_tilt_deg,steady_holds,ground_contact_after_s,miss_cause,final_mode,switch_after_s,switch_to,min_altitude_m,altitude_loss_m,max_tilt_deg,min_s1,min_s2,min_s3,mean_s1,mean_s2,mean_s3,sigma1,sigma2,sigma3,sigma1_th,sigma2_th,sigma3_th,expectations_failed,latency_p50_us,latency_p99_us,sink1_m,sink2_m,sink_said_within";

pub fn write_csv(path: &Path, results: &[CaseResult]) -> anyhow::Result<()> {
    let mut w = std::io::BufWriter::new(
        std::fs::File::create(path).with_context(|| format!("cannot create {}", path.display()))?,
    );
    writeln!(w, "{CSV_HEADER}")?;
    let v3 = |v: &[f64; 3]| format!("{} {} {}", v[0], v[1], v[2]);
    for r in results {
        let rotors: Vec<String> = r.rotors.iter().map(|x| x.to_string()).collect();
        let row = [
            r.index.to_string(),
            csv_field(&r.key),
            csv_field(&r.variant),
            r.fly.clone(),
            rotors.join("+"),
            r.efficiency.to_string(),
            r.at_s.to_string(),
            r.payload_kg.to_string(),
            v3(&r.payload_offset_m),
            v3(&r.wind_mps),
            csv_field(r.sensor.as_deref().unwrap_or("")),
            r.sensor_delay_cycles.map_or(String::new(), |d| d.to_string()),
            r.observer.map_or(String::new(), |d| d.to_string()),
            r.seed.to_string(),
            csv_field(&r.outcome),
            r.lost.to_string(),
            csv_field(r.lost_because.as_deref().unwrap_or("")),
            r.crashed.to_string(),
            r.said_safe.to_string(),
            r.verdict.name().into(),
            r.transient_beyond_bound.to_string(),
            opt(r.recovery_s),
            opt(r.steady_altitude_error_m),
            opt(r.steady_tilt_deg),
            r.steady_holds.map_or(String::new(), |h| h.to_string()),
            opt(r.ground_contact_after_s),
            csv_field(r.miss_cause.as_deref().unwrap_or("")),
            r.final_mode.clone().unwrap_or_default(),
            opt(r.switch_after_s),
            r.switch_to.clone().unwrap_or_default(),
            opt(r.min_altitude_m),
            opt(r.altitude_loss_m),
            opt(r.max_tilt_deg),
            opt(r.min_s[0]),
            opt(r.min_s[1]),
            opt(r.min_s[2]),
            opt(r.mean_s[0]),
            opt(r.mean_s[1]),
            opt(r.mean_s[2]),
            opt(r.sigma[0]),
            opt(r.sigma[1]),
            opt(r.sigma[2]),
            r.sigma_th[0].to_string(),
            r.sigma_th[1].to_string(),
            r.sigma_th[2].to_string(),
            csv_field(&r.failed.join("; ")),
            opt(r.latency_p50_us),
            opt(r.latency_p99_us),
            opt(r.sink_m[0]),
            opt(r.sink_m[1]),
            r.sink_said_within.map_or(String::new(), |w| w.to_string()),
        ];
        writeln!(w, "{}", row.join(","))?;
    }
    w.flush().with_context(|| format!("writing {}", path.display()))?;
    Ok(())
}

fn xml(s: &str) -> String {
    s.replace('&', "&amp;").replace('<', "&lt;").replace('>', "&gt;").replace('"', "&quot;").replace('\'', "&apos;")
}

/// One testsuite per (variant, fly), one testcase per case; a failure names every failed
/// expectation with its values. No times: the file is the same for the same results.
pub fn write_junit(path: &Path, summary: &CampaignSummary) -> anyhow::Result<()> {
    let mut out = String::from("<?xml version=\"1.0\" encoding=\"UTF-8\"?>\n");
    let failures = summary.cases.iter().filter(|r| !r.failed.is_empty()).count();
    out.push_str(&format!(
        "<testsuites name=\"{}\" tests=\"{}\" failures=\"{failures}\">\n",
        xml(&summary.meta.campaign),
        summary.cases.len()
    ));
    for m in &summary.confusion {
        let cases: Vec<&CaseResult> =
            summary.cases.iter().filter(|r| r.variant == m.variant && r.fly == m.fly).collect();
        let failed = cases.iter().filter(|r| !r.failed.is_empty()).count();
        let suite = format!("{}.{}.{}", summary.meta.campaign, m.variant, m.fly);
        out.push_str(&format!(
            "  <testsuite name=\"{}\" tests=\"{}\" failures=\"{failed}\" errors=\"0\">\n",
            xml(&suite),
            cases.len()
        ));
        for r in cases {
            out.push_str(&format!("    <testcase classname=\"{}\" name=\"{}\"", xml(&suite), xml(&r.key)));
            if r.failed.is_empty() {
                out.push_str("/>\n");
            } else {
                let msg = r.failed.join("; ");
                out.push_str(&format!(
                    ">\n      <failure message=\"{}\" type=\"expectation\">{}\n{}</failure>\n    </testcase>\n",
                    xml(&msg),
                    xml(&msg),
                    xml(&format!(
                        "outcome: {}; verdict: {}; switch after: {}; rerun: bench sim cases/{:06}/scenario.toml in the campaign folder",
                        r.outcome,
                        r.verdict.name(),
                        r.switch_after_s.map_or("none".into(), |t| format!("{t:.3} s")),
                        r.index
                    ))
                ));
            }
        }
        out.push_str("  </testsuite>\n");
    }
    out.push_str("</testsuites>\n");
    std::fs::write(path, out).with_context(|| format!("cannot write {}", path.display()))
}

fn colour(v: Verdict) -> RGBColor {
    match v {
        Verdict::Safe => RGBColor(76, 175, 80),
        Verdict::FalseAlarm => RGBColor(100, 149, 237),
        Verdict::LostAlarmed => RGBColor(255, 152, 0),
        Verdict::MissedAlarm => RGBColor(211, 47, 47),
        Verdict::Error => RGBColor(150, 150, 150),
    }
}

/// The failure matrix: rotor set (or payload) × η (or payload offset), one panel per failure
/// time, each cell coloured by the
/// worst verdict of its cases (missed alarm > lost with alarm > false alarm > safe) and
/// labelled with the mode flown at the end, panels stacked. One figure per variant, monitor flights (or the
/// first kind flown). Returns the PNGs written.
pub fn write_figures(dir: &Path, summary: &CampaignSummary) -> anyhow::Result<Vec<PathBuf>> {
    let mut written = Vec::new();
    for v in &summary.meta.variants {
        let Some(matrix) = Matrix::of(summary, &v.name) else { continue };
        let svg = dir.join(format!("failure-matrix-{}.svg", v.name));
        matrix.draw(&svg, &summary.meta.campaign)?;
        written.push(svg.clone());
        written.push(bench_plot::svg_to_png(&svg)?);
    }
    Ok(written)
}

/// What a failure-matrix axis shows of a case.
#[derive(Debug, Clone, Copy)]
enum Label {
    Rotors,
    Payload,
    Wind,
    Eta,
    Offset,
}

impl Label {
    fn of(self, r: &CaseResult) -> String {
        let v3 = |v: &[f64; 3]| format!("{},{},{}", v[0], v[1], v[2]);
        match self {
            Label::Rotors if r.rotors.is_empty() => "none".to_string(),
            Label::Rotors => r.rotors.iter().map(|x| x.to_string()).collect::<Vec<_>>().join("+"),
            Label::Payload => format!("{} kg", r.payload_kg),
            Label::Wind => v3(&r.wind_mps),
            Label::Eta => format!("η {}", r.efficiency),
            Label::Offset => format!("off {}", v3(&r.payload_offset_m)),
        }
    }

    /// The labels of `cases`, each once, in sweep order.
    fn distinct(self, cases: &[&CaseResult]) -> Vec<String> {
        let mut v: Vec<String> = Vec::new();
        for r in cases {
            let k = self.of(r);
            if !v.contains(&k) {
                v.push(k);
            }
        }
        v
    }
}

type Area<'a> = DrawingArea<SVGBackend<'a>, plotters::coord::Shift>;

/// One variant's failure matrix: its cases of one kind of flight, and the layout.
#[derive(Debug)]
struct Matrix<'a> {
    variant: &'a str,
    fly: String,
    cases: Vec<&'a CaseResult>,
    x: Label,
    x_name: &'static str,
    y: Label,
    cols: Vec<String>,
    rows: Vec<String>,
    /// One panel per failure time, in time order.
    times: Vec<f64>,
    label_w: u32,
    cell_w: u32,
    cell_h: u32,
}

impl<'a> Matrix<'a> {
    /// Monitor flights, or the first kind flown; none for a variant without cases.
    fn of(summary: &'a CampaignSummary, variant: &'a str) -> Option<Self> {
        let cases: Vec<&CaseResult> = summary.cases.iter().filter(|r| r.variant == variant).collect();
        let fly =
            if cases.iter().any(|r| r.fly == "monitor") { "monitor".to_string() } else { cases.first()?.fly.clone() };
        let cases: Vec<&CaseResult> = cases.into_iter().filter(|r| r.fly == fly).collect();
        // Columns: the rotor sets, or for a campaign without failures the payload, else the
        // wind; rows: η, or the payload offset. Each in sweep order.
        let varies = |l: Label| l.distinct(&cases).len() > 1;
        let (x, x_name) = if varies(Label::Rotors) {
            (Label::Rotors, "failed rotor(s)")
        } else if varies(Label::Payload) {
            (Label::Payload, "payload")
        } else if varies(Label::Wind) {
            (Label::Wind, "wind (m/s, NED)")
        } else {
            (Label::Rotors, "failed rotor(s)")
        };
        let y = if varies(Label::Eta) || !varies(Label::Offset) { Label::Eta } else { Label::Offset };
        let (cols, rows) = (x.distinct(&cases), y.distinct(&cases));
        let mut times: Vec<f64> = Vec::new();
        for r in &cases {
            if !times.contains(&r.at_s) {
                times.push(r.at_s);
            }
        }
        times.sort_by(f64::total_cmp);
        let label_w = 8 * rows.iter().map(|r| r.chars().count()).max().unwrap_or(4) as u32 + 16;
        let cell_w = (900 / cols.len().max(1)).clamp(48, 120) as u32;
        Some(Matrix { variant, fly, cases, x, x_name, y, cols, rows, times, label_w, cell_w, cell_h: 44 })
    }

    /// The panels stacked, the legend below them.
    fn draw(&self, svg: &Path, campaign: &str) -> anyhow::Result<()> {
        let pw = self.label_w + self.cell_w * self.cols.len() as u32 + 20;
        let ph = 60 + self.cell_h * self.rows.len() as u32 + 56;
        let legend_h = 40;
        // Wide enough for the legend's one line.
        let width = pw.max(1000);
        let n = self.times.len().max(1) as u32;
        let root = SVGBackend::new(svg, (width, ph * n + legend_h)).into_drawing_area();
        root.fill(&WHITE)?;
        let (panels, legend) = root.split_vertically(ph * n);
        let areas = panels.split_evenly((self.times.len().max(1), 1));
        for (area, &t) in areas.iter().zip(&self.times) {
            self.draw_panel(area, t, campaign)?;
        }
        draw_legend(&legend)?;
        root.present()?;
        Ok(())
    }

    /// The cells of failure time `t`, their row and column labels.
    fn draw_panel(&self, area: &Area, t: f64, campaign: &str) -> anyhow::Result<()> {
        let font = ("sans-serif", 15).into_font();
        let (label_w, cell_w, cell_h) = (self.label_w as i32, self.cell_w as i32, self.cell_h as i32);
        area.draw(&Text::new(
            format!("{campaign} · {} · {} · failure at t = {t} s", self.variant, self.fly),
            (10, 10),
            ("sans-serif", 17).into_font(),
        ))?;
        for (yi, row) in self.rows.iter().enumerate() {
            let y0 = 44 + (self.rows.len() - 1 - yi) as i32 * cell_h;
            area.draw(&Text::new(row.clone(), (10, y0 + 14), font.clone()))?;
            for (xi, col) in self.cols.iter().enumerate() {
                let x0 = label_w + xi as i32 * cell_w;
                let here: Vec<&&CaseResult> =
                    self.cases.iter().filter(|r| self.x.of(r) == *col && self.y.of(r) == *row && r.at_s == t).collect();
                let Some(worst) = here.iter().map(|r| r.verdict).max() else { continue };
                area.draw(&Rectangle::new([(x0, y0), (x0 + cell_w - 2, y0 + cell_h - 2)], colour(worst).filled()))?;
                let modes: BTreeSet<&str> = here.iter().filter_map(|r| r.final_mode.as_deref()).collect();
                let text: Vec<&str> = modes.into_iter().collect();
                area.draw(&Text::new(text.join("/"), (x0 + 4, y0 + 14), font.clone()))?;
            }
        }
        let yl = 44 + self.rows.len() as i32 * cell_h + 6;
        for (xi, l) in self.cols.iter().enumerate() {
            let x0 = label_w + xi as i32 * cell_w;
            area.draw(&Text::new(l.clone(), (x0 + 4, yl), font.clone()))?;
        }
        area.draw(&Text::new(self.x_name, (label_w, yl + 22), font))?;
        Ok(())
    }
}

fn draw_legend(legend: &Area) -> anyhow::Result<()> {
    let font = ("sans-serif", 15).into_font();
    let mut x = 10;
    for (v, name) in [
        (Verdict::Safe, "safe (said safe)"),
        (Verdict::FalseAlarm, "false alarm (said unsafe, was safe)"),
        (Verdict::LostAlarmed, "lost, alarm raised"),
        (Verdict::MissedAlarm, "missed alarm (said safe, was lost)"),
    ] {
        legend.draw(&Rectangle::new([(x, 10), (x + 16, 26)], colour(v).filled()))?;
        legend.draw(&Text::new(name, (x + 22, 12), font.clone()))?;
        x += 60 + 7 * name.len() as i32;
    }
    Ok(())
}

/// Everything in `dir`: CSV, summary, JUnit (and `junit` too when given), figures.
pub fn write_all(
    dir: &Path,
    meta: &Meta,
    results: &[CaseResult],
    junit: Option<&Path>,
) -> anyhow::Result<(CampaignSummary, Vec<PathBuf>)> {
    let summary = summarise(meta, results);
    let mut files = Vec::new();
    let csv = dir.join("campaign.csv");
    write_csv(&csv, &summary.cases)?;
    files.push(csv);
    let json = dir.join("summary.json");
    let mut text = serde_json::to_string_pretty(&summary).context("summary.json")?;
    text.push('\n');
    std::fs::write(&json, text).with_context(|| format!("cannot write {}", json.display()))?;
    files.push(json);
    let xml = dir.join("junit.xml");
    write_junit(&xml, &summary)?;
    files.push(xml);
    if let Some(j) = junit {
        write_junit(j, &summary)?;
        files.push(j.to_path_buf());
    }
    files.extend(write_figures(dir, &summary)?);
    Ok((summary, files))
}

/// The human report on stdout.
pub fn print(summary: &CampaignSummary, seconds: f64, flown: usize) {
    let m = &summary.meta;
    let c = &summary.counts;
    println!(
        "campaign {} ({} engine): {} of {} cases{}",
        m.campaign,
        m.engine,
        summary.cases_done,
        m.cases_total,
        if summary.complete { "" } else { " (INCOMPLETE)" }
    );
    println!(
        "outcomes: {} safe, {} lost ({} crashed), {} with failed expectations{}",
        c.safe,
        c.lost,
        c.crashed,
        c.expectations_failed,
        if c.errors > 0 { format!(", {} errors", c.errors) } else { String::new() }
    );
    println!();
    println!(
        "{:<16} {:<8} {:>6} {:>6} {:>13} {:>12} {:>13} {:>16}",
        "variant", "fly", "cases", "safe", "lost, alarmed", "false alarm", "missed alarm", "transient > bound"
    );
    for k in &summary.confusion {
        println!(
            "{:<16} {:<8} {:>6} {:>6} {:>13} {:>12} {:>13} {:>16}",
            k.variant,
            k.fly,
            k.cases,
            k.safe,
            k.lost_alarmed,
            k.false_alarms,
            k.missed_alarms,
            k.transient_beyond_bound
        );
    }
    println!("(lost: loss of control; a transient beyond its altitude bound that recovers is counted apart)");
    for k in summary.confusion.iter().filter(|k| !k.missed.is_empty()) {
        let shown: Vec<&str> = k.missed.iter().take(8).map(String::as_str).collect();
        let more = k.missed.len().saturating_sub(shown.len());
        println!(
            "  missed alarms {}/{}: {}{}",
            k.variant,
            k.fly,
            shown.join(", "),
            if more > 0 { format!(" … and {more} more") } else { String::new() }
        );
    }
    crate::companion::print(&summary.companion, m.ground_truth.max_altitude_loss_m);
    if !summary.thresholds.is_empty() {
        println!();
        println!("forced flights, every τ = 0, 0.05, … 0.95 judged as σ_th (said safe: σ ≥ τ in the window):");
        for t in &summary.thresholds {
            let at = |x: f64| t.rows.iter().find(|r| (r.sigma_th - x).abs() < 1e-9);
            let shipped = at((t.shipped * 20.0).round() / 20.0);
            let best = t.best_without_missed_alarm.and_then(at);
            println!(
                "  {:<16} {}: {} lost of {}; {}; the flown σ_th {}: {}",
                t.variant,
                t.model,
                t.lost,
                t.cases,
                match (t.lowest_without_missed_alarm, t.best_without_missed_alarm, best) {
                    (Some(lo), Some(b), Some(r)) => format!(
                        "no missed alarm from τ {lo:.2}, fewest false alarms at τ {b:.2} ({} false)",
                        r.false_alarms
                    ),
                    _ => "every τ up to 0.95 misses a loss".into(),
                },
                t.shipped,
                shipped.map_or("-".into(), |s| format!("{} missed, {} false", s.missed_alarms, s.false_alarms)),
            );
        }
    }
    let failed: Vec<&CaseResult> = summary.cases.iter().filter(|r| !r.failed.is_empty()).collect();
    if !failed.is_empty() {
        println!();
        for r in failed.iter().take(10) {
            println!("  FAIL {}: {}", r.key, r.failed.join("; "));
        }
        if failed.len() > 10 {
            println!("  … and {} more (campaign.csv, junit.xml)", failed.len() - 10);
        }
    }
    if seconds > 0.0 {
        println!();
        println!("{flown} cases flown in {seconds:.1} s ({:.0} cases per minute)", flown as f64 / seconds * 60.0);
    }
}
