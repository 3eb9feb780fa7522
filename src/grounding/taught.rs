//! What this server was taught: the prototype bank of its captures, apart from any bundle (a
//! hot swap keeps it), saved beside the captures after every change. Readers take a snapshot
//! (an `Arc`), so teaching never waits for a grounding in flight, nor one for it.

use std::path::PathBuf;
use std::sync::{Arc, Mutex, RwLock};

use crate::compose::Bank;

/// The taught examples and where they are kept.
#[derive(Default)]
pub struct Taught {
    /// The current bank (none until something is taught or loaded).
    bank: RwLock<Option<Arc<Bank>>>,
    /// The file it is saved to (none: kept in memory only, as for `zsg eval --teach`).
    file: Mutex<Option<PathBuf>>,
}

impl Taught {
    /// Keeps the bank in `file`, starting from what it holds if it exists.
    pub fn keep_in(&self, file: PathBuf) -> Result<(), crate::compose::PartError> {
        if file.exists() {
            *self.bank.write().unwrap_or_else(|e| e.into_inner()) = Some(Arc::new(Bank::load(&file)?));
        }
        *self.file.lock().unwrap_or_else(|e| e.into_inner()) = Some(file);
        Ok(())
    }

    /// The bank as it is now.
    pub fn snapshot(&self) -> Option<Arc<Bank>> {
        self.bank.read().unwrap_or_else(|e| e.into_inner()).clone()
    }

    /// Replaces the bank, unsaved (for measuring: `zsg eval --teach` with one image left out).
    pub fn set(&self, bank: Option<Arc<Bank>>) {
        *self.bank.write().unwrap_or_else(|e| e.into_inner()) = bank;
    }

    /// Changes the bank (`start` makes it when there is none yet) and saves it; the change is
    /// seen by the groundings that start after it.
    pub fn change(&self, start: impl FnOnce() -> Bank, f: impl FnOnce(&mut Bank)) -> std::io::Result<()> {
        let file = self.file.lock().unwrap_or_else(|e| e.into_inner());
        let mut bank = self.snapshot().map_or_else(start, |b| (*b).clone());
        f(&mut bank);
        if let Some(path) = file.as_ref() {
            bank.save(path)?;
        }
        *self.bank.write().unwrap_or_else(|e| e.into_inner()) = Some(Arc::new(bank));
        Ok(())
    }
}
