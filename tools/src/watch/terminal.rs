//! The terminal itself: raw mode and the alternate screen for as long as the view runs (put
//! back on every exit, a panic included), and keys read on a thread of their own.

/// Puts the terminal back: raw mode off, the main screen and the cursor back.
fn restore_terminal() {
    use crossterm::{cursor, execute, terminal};
    let _ = terminal::disable_raw_mode();
    let _ = execute!(
        std::io::stdout(),
        terminal::LeaveAlternateScreen,
        cursor::Show
    );
}

/// Raw mode and the alternate screen for as long as it lives (and a panic restores them
/// before its message is printed).
pub(super) struct TerminalGuard;

impl TerminalGuard {
    pub(super) fn enter() -> std::io::Result<Self> {
        use crossterm::{cursor, execute, terminal};
        let previous = std::panic::take_hook();
        std::panic::set_hook(Box::new(move |info| {
            restore_terminal();
            previous(info);
        }));
        terminal::enable_raw_mode()?;
        let guard = TerminalGuard;
        execute!(
            std::io::stdout(),
            terminal::EnterAlternateScreen,
            terminal::Clear(terminal::ClearType::All),
            cursor::Hide
        )?;
        Ok(guard)
    }
}

impl Drop for TerminalGuard {
    fn drop(&mut self) {
        restore_terminal();
    }
}

/// What the keyboard or the terminal said.
pub(super) enum Input {
    Quit,
    Resize,
    Failed(String),
}

/// Reads terminal events on a thread of its own and sends what matters. crossterm's reader
/// spins without returning once the terminal hangs up (a closed pty reads EOF or EIO forever),
/// so it must not run on the loop that notices the hang-up (SIGHUP, a failed draw) and exits.
pub(super) fn spawn_input() -> std::io::Result<std::sync::mpsc::Receiver<Input>> {
    use crossterm::event::{self, Event, KeyCode, KeyEventKind, KeyModifiers};
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::Builder::new()
        .name("watch-input".into())
        .spawn(move || loop {
            let input = match event::read() {
                Ok(Event::Key(key)) if key.kind == KeyEventKind::Press => {
                    let ctrl_c = key.code == KeyCode::Char('c')
                        && key.modifiers.contains(KeyModifiers::CONTROL);
                    if ctrl_c || matches!(key.code, KeyCode::Char('q') | KeyCode::Esc) {
                        Input::Quit
                    } else {
                        continue;
                    }
                }
                Ok(Event::Resize(..)) => Input::Resize,
                Ok(_) => continue,
                Err(e) => Input::Failed(e.to_string()),
            };
            let last = !matches!(input, Input::Resize);
            if tx.send(input).is_err() || last {
                return;
            }
        })?;
    Ok(rx)
}
