//! Each tenant's share of the workers. While more than one tenant is active, no tenant is
//! given more than `ceil(workers / active tenants)` workers at once. Turns by tenant alone
//! (`fair.rs`) decide who goes next, not how many workers one tenant holds: a flood would still
//! fill every worker between two frames of a quiet tenant, whose next frame then waits for a
//! flood frame to finish. A lone tenant has nobody to make room for and may use every worker.
//!
//! A step is never interrupted, so a tenant that held every worker while it was alone keeps
//! them until their frames finish; from then on it is given workers only within its share.

use std::collections::{HashMap, HashSet};
use std::time::{Duration, Instant};

use super::auth::Tenant;

/// How long a tenant still counts as active after a frame of it was answered. It must exceed
/// the gap between two frames of a streaming client, or that client's tenant would drop out
/// between frames and find every worker taken each time its next frame arrives: a LIDAR turns
/// at 10 Hz (KITTI's sensor), so a client answered within a sweep sends its next frame less
/// than 100 ms later; 250 ms leaves room for jitter and for sensors down to 4 Hz. The price:
/// for this long after a tenant's last answer, the other tenants leave its share unused.
pub const ACTIVE_WINDOW: Duration = Duration::from_millis(250);

/// Which tenants the batcher's workers are stepping, and who was active lately.
pub struct Shares {
    /// The tenants of the batch each worker is stepping; empty while it is idle.
    held: Vec<Vec<Tenant>>,
    /// Workers held per tenant, for tenants holding at least one.
    holding: HashMap<Tenant, usize>,
    /// When a frame of each tenant was last answered (only the last `ACTIVE_WINDOW` matters).
    answered: HashMap<Tenant, Instant>,
}

impl Shares {
    pub fn new(workers: usize) -> Shares {
        Shares {
            held: vec![Vec::new(); workers.max(1)],
            holding: HashMap::new(),
            answered: HashMap::new(),
        }
    }

    pub fn workers(&self) -> usize {
        self.held.len()
    }

    /// Workers stepping a batch now.
    pub fn busy_workers(&self) -> usize {
        self.held.iter().filter(|t| !t.is_empty()).count()
    }

    /// Workers stepping frames of `tenant` now.
    pub fn holding(&self, tenant: &Tenant) -> usize {
        self.holding.get(tenant).copied().unwrap_or(0)
    }

    /// `worker` starts a batch with frames of `tenants` (each counted once).
    pub fn assign(&mut self, worker: usize, mut tenants: Vec<Tenant>) {
        let mut seen = HashSet::new();
        tenants.retain(|t| seen.insert(t.clone()));
        for t in &tenants {
            *self.holding.entry(t.clone()).or_insert(0) += 1;
        }
        if let Some(slot) = self.held.get_mut(worker) {
            *slot = tenants;
        }
    }

    /// `worker` finished its batch at `now`: its tenants hold one worker fewer and count as
    /// active for `ACTIVE_WINDOW` more (the server's own internal tenant does not). Returns
    /// them.
    pub fn release(&mut self, worker: usize, now: Instant) -> Vec<Tenant> {
        let tenants = self
            .held
            .get_mut(worker)
            .map(std::mem::take)
            .unwrap_or_default();
        for t in &tenants {
            if let Some(n) = self.holding.get_mut(t) {
                *n = n.saturating_sub(1);
                if *n == 0 {
                    self.holding.remove(t);
                }
            }
            // The server's own frames (its warm-up) make no room for it afterwards: the first
            // client after a warm-up has the workers to itself.
            if !t.is_internal() {
                self.answered.insert(t.clone(), now);
            }
        }
        self.answered
            .retain(|_, at| now.saturating_duration_since(*at) < ACTIVE_WINDOW);
        tenants
    }

    /// The tenants active at `now`: holding a worker, with frames `waiting`, or answered within
    /// the last `ACTIVE_WINDOW`.
    pub fn active<'a>(
        &'a self,
        waiting: impl Iterator<Item = &'a Tenant>,
        now: Instant,
    ) -> HashSet<&'a Tenant> {
        let mut active: HashSet<&Tenant> = self.holding.keys().chain(waiting).collect();
        active.extend(
            self.answered
                .iter()
                .filter(|(_, at)| now.saturating_duration_since(**at) < ACTIVE_WINDOW)
                .map(|(t, _)| t),
        );
        active
    }

    /// The most workers one tenant may be given while `active` tenants are active.
    pub fn cap(&self, active: usize) -> usize {
        if active <= 1 {
            self.workers()
        } else {
            self.workers().div_ceil(active)
        }
    }

    /// When the next tenant that is active only by its last answer stops counting, so that
    /// the others' share may grow: the batcher wakes then if frames wait for a share.
    pub fn next_expiry(&self, now: Instant) -> Option<Instant> {
        self.answered
            .iter()
            .filter(|(t, _)| !self.holding.contains_key(*t))
            .map(|(_, at)| *at + ACTIVE_WINDOW)
            .filter(|end| *end > now)
            .min()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::server::auth::Tenant;

    #[test]
    fn a_lone_tenant_gets_every_worker_and_two_share_them() {
        let flood = Tenant::anonymous();
        let quiet = Tenant::keyed("quiet");
        let mut s = Shares::new(4);
        let t0 = Instant::now();
        assert_eq!(s.cap(s.active([&flood].into_iter(), t0).len()), 4);
        s.assign(0, vec![flood.clone()]);
        s.assign(1, vec![flood.clone(), flood.clone()]);
        assert_eq!(s.holding(&flood), 2);
        // Another tenant with a frame waiting: each may hold 2 of the 4.
        let active = s.active([&quiet].into_iter(), t0);
        assert_eq!(active.len(), 2);
        assert_eq!(s.cap(active.len()), 2);
        s.assign(2, vec![quiet.clone()]);
        assert_eq!(s.busy_workers(), 3);
        // Answered, the quiet tenant stays active for the window, then stops counting.
        assert_eq!(s.release(2, t0), vec![quiet.clone()]);
        let inside = t0 + ACTIVE_WINDOW / 2;
        assert_eq!(s.active(std::iter::empty(), inside).len(), 2);
        assert_eq!(s.next_expiry(inside), Some(t0 + ACTIVE_WINDOW));
        let after = t0 + ACTIVE_WINDOW;
        assert_eq!(s.active(std::iter::empty(), after).len(), 1);
        assert_eq!(s.next_expiry(after), None);
        assert_eq!(s.cap(1), 4);
        // Three tenants on four workers: ceil(4 / 3) = 2; five on four: 1.
        assert_eq!(s.cap(3), 2);
        assert_eq!(s.cap(5), 1);
        // The server's warm-up leaves its internal tenant inactive once answered.
        s.assign(3, vec![Tenant::internal()]);
        s.release(3, after);
        assert_eq!(s.active(std::iter::empty(), after).len(), 1);
    }

    #[test]
    fn a_tenant_holding_a_worker_is_active_and_never_expires() {
        let t = Tenant::anonymous();
        let mut s = Shares::new(2);
        let t0 = Instant::now();
        s.assign(0, vec![t.clone()]);
        s.release(0, t0);
        s.assign(1, vec![t.clone()]);
        let much_later = t0 + ACTIVE_WINDOW * 10;
        assert_eq!(s.active(std::iter::empty(), much_later).len(), 1);
        assert_eq!(s.next_expiry(t0), None, "it holds a worker");
        s.release(1, much_later);
        assert_eq!(s.holding(&t), 0);
        assert_eq!(s.busy_workers(), 0);
    }
}
