//! A memory budget: bytes that requests reserve before they allocate them (uploads before their
//! body is read, frames before they are decoded) and give back when they are done, so that what
//! the server holds for requests is bounded by configuration, whatever the clients send.

use std::sync::Arc;
use std::time::Instant;

use tokio::sync::{OwnedSemaphorePermit, Semaphore};

/// The budget counts in KiB, so that a `u32` of permits covers any single reservation.
const UNIT: u64 = 1024;

/// A budget of bytes shared by everyone who reserves from it; clone freely.
#[derive(Clone)]
pub struct MemoryBudget {
    /// One permit per KiB not reserved.
    free: Arc<Semaphore>,
    /// The whole budget in KiB, to refuse at once what could never fit.
    total: u32,
    /// The setting that sizes it, named in errors.
    setting: &'static str,
}

/// Bytes held against a budget until dropped.
#[derive(Debug)]
pub struct Reservation {
    /// The KiB held; dropping it gives them back.
    permit: OwnedSemaphorePermit,
}

/// Why a reservation was not made.
#[derive(Debug, PartialEq, thiserror::Error)]
pub enum BudgetError {
    /// More than the whole budget: waiting would not help.
    #[error("it needs {need_mib} MiB of working memory, more than the whole budget of {budget_mib} MiB ({setting}); send smaller frames or raise {setting}")]
    TooLarge {
        /// What the request needs, in MiB.
        need_mib: u64,
        /// The budget, in MiB.
        budget_mib: u64,
        /// The setting that sizes the budget.
        setting: &'static str,
    },
    /// Not enough free now (the no-wait reservation).
    #[error("the server's {budget_mib} MiB for uploads in progress ({setting}) is taken; retry shortly")]
    Busy {
        /// The budget, in MiB.
        budget_mib: u64,
        /// The setting that sizes the budget.
        setting: &'static str,
    },
    /// Not enough came free by the deadline.
    #[error("no memory came free before the request's deadline")]
    Deadline,
}

fn units(bytes: u64) -> u64 {
    bytes.div_ceil(UNIT)
}

impl MemoryBudget {
    /// A budget of `bytes`, sized by `setting` (named in its errors).
    pub fn new(bytes: u64, setting: &'static str) -> Self {
        let total = units(bytes).clamp(1, u32::MAX as u64) as u32;
        Self { free: Arc::new(Semaphore::new(total as usize)), total, setting }
    }

    /// The whole budget in bytes.
    pub fn bytes(&self) -> u64 {
        self.total as u64 * UNIT
    }

    fn need(&self, bytes: u64) -> Result<u32, BudgetError> {
        let n = units(bytes).max(1);
        if n > self.total as u64 {
            return Err(BudgetError::TooLarge { need_mib: bytes.div_ceil(1 << 20), budget_mib: self.bytes() >> 20, setting: self.setting });
        }
        Ok(n as u32)
    }

    /// Reserves `bytes` now, or says the budget is busy.
    pub fn try_reserve(&self, bytes: u64) -> Result<Reservation, BudgetError> {
        let n = self.need(bytes)?;
        let permit = self.free.clone().try_acquire_many_owned(n).map_err(|_| BudgetError::Busy { budget_mib: self.bytes() >> 20, setting: self.setting })?;
        Ok(Reservation { permit })
    }

    /// Reserves `bytes`, waiting (first come, first served) until `deadline` at most.
    pub async fn reserve_by(&self, bytes: u64, deadline: Instant) -> Result<Reservation, BudgetError> {
        let n = self.need(bytes)?;
        match tokio::time::timeout_at(deadline.into(), self.free.clone().acquire_many_owned(n)).await {
            Ok(Ok(permit)) => Ok(Reservation { permit }),
            Ok(Err(_)) | Err(_) => Err(BudgetError::Deadline),
        }
    }
}

impl Reservation {
    /// Keeps `bytes` of the reservation and gives the rest back (no-op when it holds less).
    pub fn shrink_to(&mut self, bytes: u64) {
        let keep = units(bytes).max(1) as usize;
        let excess = self.permit.num_permits().saturating_sub(keep);
        if excess > 0 {
            drop(self.permit.split(excess));
        }
    }

    /// The bytes held.
    pub fn bytes(&self) -> u64 {
        self.permit.num_permits() as u64 * UNIT
    }
}

#[cfg(test)]
mod tests {
    use std::time::Duration;

    use super::*;

    #[test]
    fn reservations_add_up_to_the_budget_and_dropping_one_frees_it() {
        let budget = MemoryBudget::new(10 << 20, "TEST");
        let a = budget.try_reserve(6 << 20).unwrap();
        assert!(matches!(budget.try_reserve(5 << 20), Err(BudgetError::Busy { budget_mib: 10, .. })));
        let b = budget.try_reserve(4 << 20).unwrap();
        drop(a);
        assert!(budget.try_reserve(6 << 20).is_ok());
        assert_eq!(b.bytes(), 4 << 20);
    }

    #[test]
    fn more_than_the_whole_budget_is_refused_naming_the_setting() {
        let budget = MemoryBudget::new(10 << 20, "ZSG_TEST_BUDGET_MIB");
        let err = budget.try_reserve(11 << 20).unwrap_err();
        assert_eq!(err, BudgetError::TooLarge { need_mib: 11, budget_mib: 10, setting: "ZSG_TEST_BUDGET_MIB" });
        assert!(err.to_string().contains("raise ZSG_TEST_BUDGET_MIB"), "{err}");
    }

    #[test]
    fn shrinking_gives_the_excess_back_at_once() {
        let budget = MemoryBudget::new(10 << 20, "TEST");
        let mut a = budget.try_reserve(8 << 20).unwrap();
        assert!(budget.try_reserve(4 << 20).is_err());
        a.shrink_to(2 << 20);
        assert_eq!(a.bytes(), 2 << 20);
        assert!(budget.try_reserve(8 << 20).is_ok());
    }

    #[tokio::test]
    async fn a_waiting_reservation_gets_its_bytes_when_they_come_free_or_gives_up_at_its_deadline() {
        let budget = MemoryBudget::new(10 << 20, "TEST");
        let held = budget.try_reserve(8 << 20).unwrap();
        let soon = Instant::now() + Duration::from_millis(50);
        assert_eq!(budget.reserve_by(4 << 20, soon).await.unwrap_err(), BudgetError::Deadline);
        let waiter = {
            let budget = budget.clone();
            tokio::spawn(async move { budget.reserve_by(4 << 20, Instant::now() + Duration::from_secs(5)).await.map(|r| r.bytes()) })
        };
        tokio::time::sleep(Duration::from_millis(30)).await;
        assert!(!waiter.is_finished(), "it waits while the bytes are held");
        drop(held);
        assert_eq!(waiter.await.unwrap(), Ok(4 << 20));
    }
}
