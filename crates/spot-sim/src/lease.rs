//! Spot's lease for the `body` resource: one owner at a time, acquired when
//! free (or stale), taken by force, retained by use, returned. Every command
//! carries a lease (the SDK's wallet sends a sub-lease whose sequence grows by
//! one per command) that is checked here.

use std::time::{Duration, Instant};

use api::lease_use_result::Status as UseStatus;
use kitpick_spot_api::api;

/// The one resource the simulated robot leases.
pub const BODY: &str = "body";

/// Lease bookkeeping.
#[derive(Debug)]
pub struct LeaseState {
    epoch: String,
    /// Root sequence number of the active lease (bumped on every acquire/take).
    root: u32,
    owner: Option<api::LeaseOwner>,
    /// The newest sequence used with the active lease.
    latest: Vec<u32>,
    last_use: Instant,
    /// Without use for this long the lease is stale and may be acquired by another client.
    pub stale_after: Duration,
}

impl LeaseState {
    /// No owner yet; `epoch` names this boot of the robot.
    pub fn new(epoch: String, stale_after: Duration) -> Self {
        Self {
            epoch,
            root: 0,
            owner: None,
            latest: Vec::new(),
            last_use: Instant::now(),
            stale_after,
        }
    }

    fn lease(&self, sequence: Vec<u32>) -> api::Lease {
        api::Lease {
            resource: BODY.into(),
            epoch: self.epoch.clone(),
            sequence,
            client_names: self
                .owner
                .as_ref()
                .map(|o| vec![o.client_name.clone()])
                .unwrap_or_default(),
        }
    }

    /// The active lease as the robot holds it (root sequence only).
    pub fn active(&self) -> Option<api::Lease> {
        self.owner.as_ref().map(|_| self.lease(vec![self.root]))
    }

    /// The current owner.
    pub fn owner(&self) -> Option<&api::LeaseOwner> {
        self.owner.as_ref()
    }

    /// Whether the owner has gone quiet for longer than [`LeaseState::stale_after`].
    pub fn is_stale(&self, now: Instant) -> bool {
        self.owner.is_some() && now.duration_since(self.last_use) > self.stale_after
    }

    fn grant(&mut self, owner: api::LeaseOwner, now: Instant) -> api::Lease {
        self.root += 1;
        self.owner = Some(owner);
        self.latest = vec![self.root];
        self.last_use = now;
        self.lease(vec![self.root])
    }

    /// `AcquireLease`: succeeds when nobody holds the lease or its holder went stale.
    pub fn acquire(
        &mut self,
        resource: &str,
        owner: api::LeaseOwner,
        now: Instant,
    ) -> api::AcquireLeaseResponse {
        use api::acquire_lease_response::Status;
        let mut r = api::AcquireLeaseResponse::default();
        if resource != BODY {
            r.status = Status::InvalidResource as i32;
            return r;
        }
        if self.owner.is_some() && !self.is_stale(now) {
            r.status = Status::ResourceAlreadyClaimed as i32;
            r.lease = self.active();
            r.lease_owner = self.owner.clone();
            return r;
        }
        r.lease = Some(self.grant(owner.clone(), now));
        r.lease_owner = Some(owner);
        r.status = Status::Ok as i32;
        r
    }

    /// `TakeLease`: always succeeds; the previous holder's leases become older.
    pub fn take(
        &mut self,
        resource: &str,
        owner: api::LeaseOwner,
        now: Instant,
    ) -> api::TakeLeaseResponse {
        use api::take_lease_response::Status;
        let mut r = api::TakeLeaseResponse::default();
        if resource != BODY {
            r.status = Status::InvalidResource as i32;
            return r;
        }
        r.lease = Some(self.grant(owner.clone(), now));
        r.lease_owner = Some(owner);
        r.status = Status::Ok as i32;
        r
    }

    /// `ReturnLease`: the holder gives the lease back.
    pub fn give_back(&mut self, lease: Option<&api::Lease>) -> api::return_lease_response::Status {
        use api::return_lease_response::Status;
        let Some(lease) = lease else {
            return Status::InvalidResource;
        };
        if lease.resource != BODY {
            return Status::InvalidResource;
        }
        if self.owner.is_none()
            || lease.epoch != self.epoch
            || lease.sequence.first() != Some(&self.root)
        {
            return Status::NotActiveLease;
        }
        self.owner = None;
        Status::Ok
    }

    /// Checks a lease sent with a command and records its use.
    pub fn check(&mut self, lease: Option<&api::Lease>, now: Instant) -> api::LeaseUseResult {
        self.check_use(lease, now, true)
    }

    /// Checks a retained lease: the holder's current sub-lease, which may
    /// be older than a command it sent at the same time (the SDK's keep-alive
    /// retains the wallet's lease while commands advance it), so only the
    /// holder's root lease is checked.
    pub fn retain(&mut self, lease: Option<&api::Lease>, now: Instant) -> api::LeaseUseResult {
        self.check_use(lease, now, false)
    }

    fn check_use(
        &mut self,
        lease: Option<&api::Lease>,
        now: Instant,
        replay: bool,
    ) -> api::LeaseUseResult {
        let mut r = api::LeaseUseResult {
            attempted_lease: lease.cloned(),
            latest_known_lease: self.active(),
            owner: self.owner.clone(),
            ..Default::default()
        };
        let status = match lease {
            None => UseStatus::InvalidLease,
            Some(l) if l.resource != BODY || l.sequence.is_empty() => UseStatus::InvalidLease,
            Some(l) if l.epoch != self.epoch => UseStatus::WrongEpoch,
            Some(l) if l.sequence[0] < self.root => UseStatus::Older,
            Some(l) if l.sequence[0] > self.root => UseStatus::InvalidLease,
            Some(_) if self.owner.is_none() => UseStatus::Revoked,
            // A sub-lease older than one already used (a replayed command).
            Some(l) if replay && l.sequence < self.latest => UseStatus::Older,
            Some(l) => {
                if l.sequence > self.latest {
                    self.latest = l.sequence.clone();
                }
                self.last_use = now;
                UseStatus::Ok
            }
        };
        r.status = status as i32;
        r
    }

    /// `ListLeases`.
    pub fn list(&self, now: Instant) -> Vec<api::LeaseResource> {
        vec![api::LeaseResource {
            resource: BODY.into(),
            lease: self.active(),
            lease_owner: self.owner.clone(),
            is_stale: self.is_stale(now),
            ..Default::default()
        }]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn owner(name: &str) -> api::LeaseOwner {
        api::LeaseOwner {
            client_name: name.into(),
            user_name: "user".into(),
        }
    }

    fn sub(l: &api::Lease, seq: &[u32]) -> api::Lease {
        let mut l = l.clone();
        l.sequence = seq.to_vec();
        l
    }

    #[test]
    fn acquire_use_take_return() {
        let t0 = Instant::now();
        let mut s = LeaseState::new("boot".into(), Duration::from_secs(5));
        let a = s.acquire(BODY, owner("a"), t0);
        assert_eq!(a.status, api::acquire_lease_response::Status::Ok as i32);
        let lease = a.lease.unwrap();
        assert_eq!(lease.sequence, vec![1]);
        // A second client cannot acquire a held lease.
        let b = s.acquire(BODY, owner("b"), t0);
        assert_eq!(
            b.status,
            api::acquire_lease_response::Status::ResourceAlreadyClaimed as i32
        );
        // Sub-leases with growing sequences are accepted, a replay is older.
        assert_eq!(
            s.check(Some(&sub(&lease, &[1, 1])), t0).status,
            UseStatus::Ok as i32
        );
        assert_eq!(
            s.check(Some(&sub(&lease, &[1, 2])), t0).status,
            UseStatus::Ok as i32
        );
        assert_eq!(
            s.check(Some(&sub(&lease, &[1, 1])), t0).status,
            UseStatus::Older as i32
        );
        assert_eq!(s.check(None, t0).status, UseStatus::InvalidLease as i32);
        // A retain of the holder's sub-lease racing a newer command is fine.
        assert_eq!(
            s.retain(Some(&sub(&lease, &[1, 1])), t0).status,
            UseStatus::Ok as i32
        );
        let mut wrong = sub(&lease, &[1, 3]);
        wrong.epoch = "other".into();
        assert_eq!(
            s.check(Some(&wrong), t0).status,
            UseStatus::WrongEpoch as i32
        );
        // Taken by b: a's lease is older from now on.
        let t = s.take(BODY, owner("b"), t0);
        let lease_b = t.lease.unwrap();
        assert_eq!(
            s.check(Some(&sub(&lease, &[1, 9])), t0).status,
            UseStatus::Older as i32
        );
        assert_eq!(
            s.give_back(Some(&lease)),
            api::return_lease_response::Status::NotActiveLease
        );
        assert_eq!(
            s.give_back(Some(&lease_b)),
            api::return_lease_response::Status::Ok
        );
        assert_eq!(
            s.check(Some(&sub(&lease_b, &[2, 1])), t0).status,
            UseStatus::Revoked as i32
        );
    }

    #[test]
    fn a_stale_lease_can_be_acquired() {
        let t0 = Instant::now();
        let mut s = LeaseState::new("boot".into(), Duration::from_millis(10));
        s.acquire(BODY, owner("a"), t0);
        let later = t0 + Duration::from_millis(50);
        assert!(s.is_stale(later));
        let b = s.acquire(BODY, owner("b"), later);
        assert_eq!(b.status, api::acquire_lease_response::Status::Ok as i32);
        assert_eq!(b.lease.unwrap().sequence, vec![2]);
    }
}
