//! glibc's allocator, set up for a server that allocates and frees large buffers (uploads,
//! decoded frames) on many threads. By default glibc gives threads arenas of their own (up to
//! eight per core) and keeps freed buffers of up to 32 MiB in them, so resident memory climbs
//! well past what requests hold (a half-hour hostile soak reached 1.3 GiB with the memory
//! budgets at 768 MiB). Two arenas keep it near the budgets, at no latency cost measured (see
//! the README's "Limits and protection"). glibc reads the setting only when a process starts,
//! so `zsg serve` puts it in its environment and executes itself again, once; a value the user
//! gave is kept.

use std::os::unix::process::CommandExt;

/// The settings, as glibc's environment variables.
const SETTINGS: [(&str, &str); 1] = [("MALLOC_ARENA_MAX", "2")];

/// Marks the second start, so that it does not execute itself again.
const DONE: &str = "ZSG_MALLOC_SET";

/// Executes this process again with the allocator settings in its environment, unless they are
/// there already (or the user set them); returns only when it did not (or could not) do so.
pub fn tune_and_reexec() {
    if cfg!(not(all(target_os = "linux", target_env = "gnu"))) || std::env::var_os(DONE).is_some() {
        return;
    }
    let Ok(exe) = std::env::current_exe() else { return };
    let mut cmd = std::process::Command::new(exe);
    cmd.args(std::env::args_os().skip(1)).env(DONE, "1");
    for (name, value) in SETTINGS {
        if std::env::var_os(name).is_none() {
            cmd.env(name, value);
        }
    }
    // exec returns only on failure; the server then runs with glibc's defaults.
    let err = cmd.exec();
    tracing::warn!(error = %err, "could not restart with the allocator settings; running with glibc's defaults");
}
