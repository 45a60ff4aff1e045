//! The batcher's waiting frames, served round-robin by tenant: a tenant with hundreds of
//! frames queued takes one turn like a tenant with one, so a client that floods the server
//! delays its own frames, not everyone's. Within a tenant frames keep their arrival order.

use std::collections::{HashSet, VecDeque};
use std::sync::Arc;

use super::auth::Tenant;
use super::target::Job;

#[derive(Default)]
pub struct FairQueue {
    /// One lane per tenant with frames waiting; the front lane has the next turn.
    lanes: VecDeque<(Tenant, VecDeque<Job>)>,
    len: usize,
}

impl FairQueue {
    pub fn len(&self) -> usize {
        self.len
    }

    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    pub fn push(&mut self, job: Job) {
        self.len += 1;
        let owner = &job.session.owner;
        match self.lanes.iter_mut().find(|(t, _)| t == owner) {
            Some((_, lane)) => lane.push_back(job),
            None => self.lanes.push_back((owner.clone(), VecDeque::from([job]))),
        }
    }

    pub fn extend(&mut self, jobs: impl IntoIterator<Item = Job>) {
        for job in jobs {
            self.push(job);
        }
    }

    /// The tenants with frames waiting.
    pub fn tenants(&self) -> impl Iterator<Item = &Tenant> {
        self.lanes.iter().map(|(t, _)| t)
    }

    /// The oldest job, of a target (session id, place in its frame) not in `busy`, of the first tenant in turn that
    /// `may_take` allows; that tenant then goes to the back. Tenants passed over keep their
    /// turn, and frames of a busy session stay, in order, for a later batch.
    pub fn pop(
        &mut self,
        busy: &HashSet<(Arc<str>, u32)>,
        may_take: impl Fn(&Tenant) -> bool,
    ) -> Option<Job> {
        for i in 0..self.lanes.len() {
            let (tenant, lane) = &mut self.lanes[i];
            if !may_take(tenant) {
                continue;
            }
            let Some(at) = lane.iter().position(|j| !busy.contains(&j.key())) else {
                continue;
            };
            let job = lane.remove(at)?;
            if let Some((tenant, lane)) = self.lanes.remove(i)
                && !lane.is_empty()
            {
                self.lanes.push_back((tenant, lane));
            }
            self.len -= 1;
            return Some(job);
        }
        None
    }
}

#[cfg(test)]
mod tests {
    use std::time::Instant;

    use super::*;
    use crate::geometry::PointCloud;
    use crate::server::session::{Session, test_session};
    use crate::server::target::test_target;

    fn session(id: &str, owner: Tenant) -> Arc<Session> {
        test_session(id, owner)
    }

    /// A job of `session`'s one target, marked `seq` (carried as the target's seed, which
    /// the queue never reads).
    fn job(session: &Arc<Session>, seq: u64) -> Job {
        let now = Instant::now();
        let mut target = test_target();
        target.seed = seq;
        Job {
            session: session.clone(),
            index: 0,
            target,
            frame: Arc::new(PointCloud::default()),
            oracle: None,
            enqueued: now,
            deadline: now,
            reply: tokio::sync::oneshot::channel().0,
        }
    }

    #[tokio::test]
    async fn tenants_take_turns_and_sessions_keep_their_order() {
        let flooder: Vec<_> = (0..3)
            .map(|i| session(&format!("flood-{i}"), Tenant::anonymous()))
            .collect();
        let quiet = session("quiet", Tenant::internal());
        let mut q = FairQueue::default();
        for s in &flooder {
            q.push(job(s, 1));
            q.push(job(s, 2));
        }
        q.push(job(&quiet, 1));
        assert_eq!(q.len(), 7);
        let none = HashSet::new();
        let order: Vec<(String, u64)> = std::iter::from_fn(|| q.pop(&none, |_| true))
            .map(|j| (j.session.id.to_string(), j.target.seed))
            .collect();
        // The quiet tenant's one frame goes second, not after the flood's six.
        assert_eq!(order[0], ("flood-0".to_string(), 1));
        assert_eq!(order[1], ("quiet".to_string(), 1));
        let flood_0: Vec<u64> = order
            .iter()
            .filter(|(id, _)| id == "flood-0")
            .map(|(_, seq)| *seq)
            .collect();
        assert_eq!(flood_0, [1, 2]);
        assert!(q.is_empty());
    }

    #[tokio::test]
    async fn a_busy_session_is_skipped_not_reordered() {
        let a = session("a", Tenant::anonymous());
        let b = session("b", Tenant::anonymous());
        let mut q = FairQueue::default();
        q.extend([job(&a, 1), job(&a, 2), job(&b, 1)]);
        let busy: HashSet<(Arc<str>, u32)> = HashSet::from([("a".into(), 0)]);
        assert_eq!(&*q.pop(&busy, |_| true).unwrap().session.id, "b");
        assert!(q.pop(&busy, |_| true).is_none(), "only a's frames are left");
        let seqs: Vec<u64> = std::iter::from_fn(|| q.pop(&HashSet::new(), |_| true))
            .map(|j| j.target.seed)
            .collect();
        assert_eq!(seqs, [1, 2]);
    }

    #[tokio::test]
    async fn a_tenant_passed_over_keeps_its_turn() {
        let flood = session("flood", Tenant::anonymous());
        let quiet = session("quiet", Tenant::internal());
        let mut q = FairQueue::default();
        q.extend([job(&flood, 1), job(&flood, 2)]);
        q.push(job(&quiet, 1));
        let none = HashSet::new();
        let not_flood = |t: &Tenant| t.is_internal();
        assert_eq!(&*q.pop(&none, not_flood).unwrap().session.id, "quiet");
        assert!(
            q.pop(&none, not_flood).is_none(),
            "only the flood's frames are left"
        );
        assert_eq!(q.tenants().count(), 1);
        assert_eq!(q.pop(&none, |_| true).unwrap().target.seed, 1);
    }
}
