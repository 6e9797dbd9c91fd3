//! The console's keys: what each one asks for, and the prompts for typed values. Pure: the
//! loop carries out the [`Action`] (send a fault, signal the orchestrator, quit).

use hil_harness::config::scenario::{FaultKind, SensorChannel};
use ratatui::crossterm::event::{KeyCode, KeyEvent, KeyModifiers};

use super::model::Model;

/// The presets behind single keys.
pub const PAYLOAD: FaultKind = FaultKind::Payload { mass_kg: 0.1, offset_m: [0.05, 0.0, 0.0], attach: true };
pub const WIND: FaultKind = FaultKind::Wind { velocity_mps: [4.0, 0.0, 0.0], gust_mps: 1.0, gust_tau_s: 1.0 };
pub const ALTITUDE_BIAS: FaultKind =
    FaultKind::Sensor { channel: SensorChannel::Altitude, bias: 0.3, noise_scale: 1.0 };

/// The key help, one line per group, as the screen shows it.
pub const HELP: [&str; 4] = [
    "rotor: 1-8/←→ select  f fail (η 0)  h half (η 0.5)  r restore (η 1)  e type η",
    "when:  t at sim time T (typed; next fault only)  n now",
    "other: p payload +100 g  w wind 4 m/s  b altitude bias +0.3 m  c clear all faults",
    "run:   s stop the run (asks)  q quit (asks while the run goes on)",
];

#[derive(Debug, Clone, PartialEq)]
pub enum Prompt {
    Efficiency(String),
    Time(String),
    /// "Stop the run?"
    Stop,
    /// Quit asked while the run goes on: stop it, detach, or stay.
    Quit,
}

#[derive(Debug, Clone, PartialEq)]
pub enum Action {
    None,
    /// Send these faults, at this simulated time or at the next cycle.
    Inject {
        faults: Vec<FaultKind>,
        at_s: Option<f64>,
    },
    /// SIGINT to the orchestrator, as Ctrl-C: zero hold, then a finalised recording.
    Stop,
    Quit,
}

/// What the operator has chosen so far, and the last message for them.
#[derive(Debug, Clone, PartialEq)]
pub struct Ui {
    /// Selected rotor, 1-based.
    pub rotor: usize,
    /// The next fault applies at this simulated time instead of the next cycle.
    pub at_s: Option<f64>,
    pub prompt: Option<Prompt>,
    /// (message, is an error).
    pub status: Option<(String, bool)>,
}

impl Default for Ui {
    fn default() -> Self {
        Ui { rotor: 1, at_s: None, prompt: None, status: None }
    }
}

impl Ui {
    fn say(&mut self, msg: impl Into<String>, error: bool) -> Action {
        self.status = Some((msg.into(), error));
        Action::None
    }

    fn inject(&mut self, m: &Model, faults: Vec<FaultKind>) -> Action {
        if m.ended() {
            return self.say("the run has ended: nothing to inject into", true);
        }
        if faults.is_empty() {
            return self.say("no fault to clear", false);
        }
        Action::Inject { faults, at_s: self.at_s.take() }
    }

    fn rotor(&mut self, m: &Model, efficiency: f64) -> Action {
        let rotor = self.rotor;
        self.inject(m, vec![FaultKind::Rotor { rotor, efficiency }])
    }

    /// One key press (or repeat) while the console runs.
    pub fn on_key(&mut self, key: KeyEvent, m: &Model) -> Action {
        let ctrl_c = key.code == KeyCode::Char('c') && key.modifiers.contains(KeyModifiers::CONTROL);
        if let Some(p) = self.prompt.take() {
            return self.on_prompt_key(p, key, ctrl_c, m);
        }
        let n = m.info.n_rotors.max(1);
        match key.code {
            _ if ctrl_c => self.quit(m),
            KeyCode::Char('q') | KeyCode::Esc => self.quit(m),
            KeyCode::Char(d @ '1'..='8') => {
                let r = d as usize - '0' as usize;
                if r > n {
                    return self.say(format!("rotor {r}: this airframe has {n} rotors"), true);
                }
                self.rotor = r;
                Action::None
            }
            KeyCode::Left | KeyCode::Up => {
                self.rotor = if self.rotor <= 1 { n } else { self.rotor - 1 };
                Action::None
            }
            KeyCode::Right | KeyCode::Down => {
                self.rotor = self.rotor % n + 1;
                Action::None
            }
            KeyCode::Char('f') => self.rotor(m, 0.0),
            KeyCode::Char('h') => self.rotor(m, 0.5),
            KeyCode::Char('r') => self.rotor(m, 1.0),
            KeyCode::Char('e') => {
                self.prompt = Some(Prompt::Efficiency(String::new()));
                Action::None
            }
            KeyCode::Char('t') => {
                self.prompt = Some(Prompt::Time(String::new()));
                Action::None
            }
            KeyCode::Char('n') => {
                self.at_s = None;
                Action::None
            }
            KeyCode::Char('p') => self.inject(m, vec![PAYLOAD]),
            KeyCode::Char('w') => self.inject(m, vec![WIND]),
            KeyCode::Char('b') => self.inject(m, vec![ALTITUDE_BIAS]),
            KeyCode::Char('c') => {
                let clear = m.clearing_faults();
                self.inject(m, clear)
            }
            KeyCode::Char('s') if !m.ended() => {
                self.prompt = Some(Prompt::Stop);
                Action::None
            }
            _ => Action::None,
        }
    }

    fn quit(&mut self, m: &Model) -> Action {
        if m.ended() {
            return Action::Quit;
        }
        self.prompt = Some(Prompt::Quit);
        Action::None
    }

    fn on_prompt_key(&mut self, p: Prompt, key: KeyEvent, ctrl_c: bool, m: &Model) -> Action {
        match (p, key.code) {
            (_, KeyCode::Esc) => Action::None,
            (Prompt::Quit, _) if ctrl_c => Action::None,
            (Prompt::Stop, KeyCode::Char('y')) | (Prompt::Quit, KeyCode::Char('s')) => Action::Stop,
            (Prompt::Quit, KeyCode::Char('d')) => Action::Quit,
            (Prompt::Stop | Prompt::Quit, _) => Action::None,
            (Prompt::Efficiency(_) | Prompt::Time(_), _) if ctrl_c => Action::None,
            (Prompt::Efficiency(mut t), KeyCode::Char(c)) if c.is_ascii_digit() || c == '.' => {
                t.push(c);
                self.prompt = Some(Prompt::Efficiency(t));
                Action::None
            }
            (Prompt::Time(mut t), KeyCode::Char(c)) if c.is_ascii_digit() || c == '.' => {
                t.push(c);
                self.prompt = Some(Prompt::Time(t));
                Action::None
            }
            (Prompt::Efficiency(mut t), KeyCode::Backspace) => {
                t.pop();
                self.prompt = Some(Prompt::Efficiency(t));
                Action::None
            }
            (Prompt::Time(mut t), KeyCode::Backspace) => {
                t.pop();
                self.prompt = Some(Prompt::Time(t));
                Action::None
            }
            (Prompt::Efficiency(t), KeyCode::Enter) => match t.parse::<f64>() {
                Ok(eta) if (0.0..=1.0).contains(&eta) => self.rotor(m, eta),
                _ => self.say(format!("efficiency `{t}`: give a number in [0, 1]"), true),
            },
            (Prompt::Time(t), KeyCode::Enter) => {
                let end = m.info.duration_s();
                match t.parse::<f64>() {
                    Ok(at) if at.is_finite() && at >= 0.0 && at < end => {
                        self.at_s = Some(at);
                        self.say(format!("the next fault applies at t = {at:.3} s"), false)
                    }
                    _ => self.say(format!("time `{t}`: give a simulated time in [0, {end}) s"), true),
                }
            }
            (p @ (Prompt::Efficiency(_) | Prompt::Time(_)), _) => {
                self.prompt = Some(p);
                Action::None
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::watch::model::tests::info;

    fn key(c: KeyCode) -> KeyEvent {
        KeyEvent::new(c, KeyModifiers::NONE)
    }

    fn press(ui: &mut Ui, m: &Model, keys: &str) -> Vec<Action> {
        keys.chars().map(|c| ui.on_key(key(if c == '\n' { KeyCode::Enter } else { KeyCode::Char(c) }), m)).collect()
    }

    fn model() -> Model {
        Model::new(info(), &[], 10.0).expect("model")
    }

    #[test]
    fn a_rotor_is_selected_then_failed() {
        let (mut ui, m) = (Ui::default(), model());
        let a = press(&mut ui, &m, "3f");
        assert_eq!(a[1], Action::Inject { faults: vec![FaultKind::Rotor { rotor: 3, efficiency: 0.0 }], at_s: None });
        // Rotor 7 does not exist on a hexacopter: refused, selection kept.
        assert_eq!(press(&mut ui, &m, "7"), [Action::None]);
        assert_eq!(ui.rotor, 3);
        assert!(ui.status.as_ref().is_some_and(|(s, err)| *err && s.contains("6 rotors")));
        ui.on_key(key(KeyCode::Left), &m);
        ui.on_key(key(KeyCode::Left), &m);
        ui.on_key(key(KeyCode::Left), &m);
        assert_eq!(ui.rotor, 6);
    }

    #[test]
    fn typed_efficiency_and_time_apply_to_the_next_fault_only() {
        let (mut ui, m) = (Ui::default(), model());
        press(&mut ui, &m, "t7.5\n");
        assert_eq!(ui.at_s, Some(7.5));
        let a = press(&mut ui, &m, "2e0.25\n");
        assert_eq!(
            a.last(),
            Some(&Action::Inject { faults: vec![FaultKind::Rotor { rotor: 2, efficiency: 0.25 }], at_s: Some(7.5) })
        );
        assert_eq!(ui.at_s, None);
        // Out of range: a clear message, nothing sent.
        assert_eq!(press(&mut ui, &m, "e1.5\n").last(), Some(&Action::None));
        assert!(ui.status.as_ref().is_some_and(|(s, err)| *err && s.contains("[0, 1]")));
        assert_eq!(press(&mut ui, &m, "t99\n").last(), Some(&Action::None));
        assert!(ui.status.as_ref().is_some_and(|(s, _)| s.contains("[0, 12) s")), "{:?}", ui.status);
        assert_eq!(ui.at_s, None);
    }

    #[test]
    fn quitting_a_running_run_asks_and_stop_needs_a_yes() {
        let (mut ui, mut m) = (Ui::default(), model());
        assert_eq!(press(&mut ui, &m, "q"), [Action::None]);
        assert_eq!(ui.prompt, Some(Prompt::Quit));
        assert_eq!(press(&mut ui, &m, "x"), [Action::None]);
        assert_eq!(ui.prompt, None);
        assert_eq!(press(&mut ui, &m, "qd"), [Action::None, Action::Quit]);
        assert_eq!(press(&mut ui, &m, "sn"), [Action::None, Action::None]);
        assert_eq!(press(&mut ui, &m, "sy"), [Action::None, Action::Stop]);
        let ctrl_c = KeyEvent::new(KeyCode::Char('c'), KeyModifiers::CONTROL);
        assert_eq!(ui.on_key(ctrl_c, &m), Action::None);
        assert_eq!(ui.prompt, Some(Prompt::Quit));
        m.end("completed");
        ui.prompt = None;
        assert_eq!(ui.on_key(ctrl_c, &m), Action::Quit);
        assert_eq!(press(&mut ui, &m, "f"), [Action::None]);
        assert!(ui.status.as_ref().is_some_and(|(s, _)| s.contains("ended")));
    }
}
