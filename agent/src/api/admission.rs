//! Which connections the API keeps while they send a request's headers, so that clients who
//! connect and then dawdle (a slowloris: header bytes at 1 byte/s, no token needed) cannot hold
//! the slots a real client needs.
//!
//! The server accepts every connection at once and registers it here. A connection is
//! *reading* from its accept (and again after each answer, waiting for the next request's
//! headers on a keep-alive connection) until its request head is complete; then it is
//! *serving* until the answer has been handed over. A reading connection has
//! [`Limits::header_timeout`] to finish its headers ([`Admission::deadline`]). At most
//! [`Limits::max_reading`] connections read at once, at most [`Limits::max_reading_per_peer`]
//! from one address; a connection that would pass a bound is taken and the oldest reading
//! connection is shed instead — of the same address at the per-address bound, of the address
//! with the most reading connections at the total bound. A client that sends its headers at
//! once is therefore through before a flood of new connections reaches it, even from the
//! attacker's own (loopback) address, while attackers only ever push each other out.
//!
//! Pure bookkeeping (time is passed in); the server owns the sockets and closes what this says.
//! `H` is the caller's handle to wake a connection's task (a `Notify` there, a number in tests).

use std::collections::{BTreeMap, BTreeSet, HashMap};
use std::net::IpAddr;
use std::time::{Duration, Instant};

/// The bounds on reading connections.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Limits {
    /// Time a connection gets to complete a request's headers.
    pub header_timeout: Duration,
    /// Reading connections at most, in total.
    pub max_reading: usize,
    /// Reading connections at most from one address.
    pub max_reading_per_peer: usize,
}

#[derive(Debug)]
struct Conn<H> {
    peer: IpAddr,
    /// `Some((order, since))` while reading: `order` keys it in the oldest-first indexes.
    reading: Option<(u64, Instant)>,
    handle: H,
}

/// The connections the server holds and the phase each is in.
#[derive(Debug)]
pub struct Admission<H> {
    limits: Limits,
    conns: HashMap<u64, Conn<H>>,
    /// Reading connections, oldest first: order → id.
    reading: BTreeMap<u64, u64>,
    /// Reading connections of each address: the orders, oldest first.
    by_peer: HashMap<IpAddr, BTreeSet<u64>>,
    next_id: u64,
    next_order: u64,
}

impl<H: Clone> Admission<H> {
    /// No connection yet.
    pub fn new(limits: Limits) -> Self {
        Self {
            limits: Limits {
                max_reading: limits.max_reading.max(1),
                max_reading_per_peer: limits.max_reading_per_peer.max(1),
                ..limits
            },
            conns: HashMap::new(),
            reading: BTreeMap::new(),
            by_peer: HashMap::new(),
            next_id: 1,
            next_order: 1,
        }
    }

    /// Registers a connection just accepted from `peer` (reading from `now`): its id, and the
    /// handles of the connections shed to make room, which the caller must close. They are
    /// forgotten here already.
    pub fn admit(&mut self, peer: IpAddr, now: Instant, handle: H) -> (u64, Vec<H>) {
        let id = self.next_id;
        self.next_id += 1;
        self.conns.insert(id, Conn { peer, reading: None, handle });
        let shed = self.start_reading(id, now);
        (id, shed)
    }

    /// The connection's request head is complete: it is serving, with no deadline.
    pub fn head_done(&mut self, id: u64) {
        self.stop_reading(id);
    }

    /// The connection's answer has been handed over: it reads the next request's headers
    /// from `now` (keep-alive). Returns the handles of connections shed to make room.
    pub fn answer_done(&mut self, id: u64, now: Instant) -> Vec<H> {
        if self.conns.get(&id).is_none_or(|c| c.reading.is_some()) {
            return Vec::new();
        }
        self.start_reading(id, now)
    }

    /// Forgets a connection that ended.
    pub fn close(&mut self, id: u64) {
        self.stop_reading(id);
        self.conns.remove(&id);
    }

    /// Sheds the oldest reading connection (the server is out of file descriptors): its handle.
    pub fn shed_oldest(&mut self) -> Option<H> {
        let (_, &id) = self.reading.first_key_value()?;
        self.shed(id)
    }

    /// Whether the connection is still held (not shed, not closed).
    pub fn holds(&self, id: u64) -> bool {
        self.conns.contains_key(&id)
    }

    /// When a reading connection's time to complete its headers runs out; `None` while it is
    /// serving (or unknown).
    pub fn deadline(&self, id: u64) -> Option<Instant> {
        let (_, since) = self.conns.get(&id)?.reading?;
        Some(since + self.limits.header_timeout)
    }

    /// Connections held.
    pub fn len(&self) -> usize {
        self.conns.len()
    }

    /// True when no connection is held.
    pub fn is_empty(&self) -> bool {
        self.conns.is_empty()
    }

    /// Connections reading a request's headers.
    pub fn reading(&self) -> usize {
        self.reading.len()
    }

    fn start_reading(&mut self, id: u64, now: Instant) -> Vec<H> {
        let Some(peer) = self.conns.get(&id).map(|c| c.peer) else { return Vec::new() };
        let mut shed = Vec::new();
        // At the per-address bound the address's oldest goes; at the total bound, the oldest of
        // the address holding the most (the oldest overall among equals).
        while self.by_peer.get(&peer).map_or(0, BTreeSet::len) >= self.limits.max_reading_per_peer {
            match self.oldest_of(peer).and_then(|victim| self.shed(victim)) {
                Some(h) => shed.push(h),
                None => break,
            }
        }
        while self.reading.len() >= self.limits.max_reading {
            match self.busiest_oldest().and_then(|victim| self.shed(victim)) {
                Some(h) => shed.push(h),
                None => break,
            }
        }
        let order = self.next_order;
        self.next_order += 1;
        if let Some(c) = self.conns.get_mut(&id) {
            c.reading = Some((order, now));
        }
        self.reading.insert(order, id);
        self.by_peer.entry(peer).or_default().insert(order);
        shed
    }

    fn stop_reading(&mut self, id: u64) {
        let Some(c) = self.conns.get_mut(&id) else { return };
        let Some((order, _)) = c.reading.take() else { return };
        let peer = c.peer;
        self.reading.remove(&order);
        if let Some(set) = self.by_peer.get_mut(&peer) {
            set.remove(&order);
            if set.is_empty() {
                self.by_peer.remove(&peer);
            }
        }
    }

    fn shed(&mut self, id: u64) -> Option<H> {
        self.stop_reading(id);
        self.conns.remove(&id).map(|c| c.handle)
    }

    fn oldest_of(&self, peer: IpAddr) -> Option<u64> {
        let order = self.by_peer.get(&peer)?.first()?;
        self.reading.get(order).copied()
    }

    fn busiest_oldest(&self) -> Option<u64> {
        let (_, set) = self
            .by_peer
            .values()
            .filter_map(|set| Some((set.first()?, set)))
            .max_by(|(oa, a), (ob, b)| a.len().cmp(&b.len()).then(ob.cmp(oa)))?;
        set.first().and_then(|order| self.reading.get(order).copied())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ip(last: u8) -> IpAddr {
        IpAddr::from([10, 0, 0, last])
    }

    fn limits(total: usize, per_peer: usize) -> Limits {
        Limits { header_timeout: Duration::from_secs(3), max_reading: total, max_reading_per_peer: per_peer }
    }

    #[test]
    fn deadlines_follow_the_phase() {
        let t0 = Instant::now();
        let mut a = Admission::new(limits(8, 8));
        let (id, shed) = a.admit(ip(1), t0, 1);
        assert!(shed.is_empty());
        assert_eq!(a.deadline(id), Some(t0 + Duration::from_secs(3)));
        a.head_done(id);
        assert_eq!(a.deadline(id), None, "serving has no header deadline");
        assert_eq!(a.reading(), 0);
        let t1 = t0 + Duration::from_secs(10);
        assert!(a.answer_done(id, t1).is_empty());
        assert_eq!(a.deadline(id), Some(t1 + Duration::from_secs(3)), "keep-alive: a new deadline");
        a.close(id);
        assert!(!a.holds(id) && a.is_empty() && a.reading() == 0);
        // Late calls on a closed connection change nothing.
        a.head_done(id);
        assert!(a.answer_done(id, t1).is_empty());
        assert!(a.is_empty() && a.reading() == 0);
    }

    /// A flood from one address sheds its own oldest; a client that finished its headers at
    /// once (serving) is never shed, even from that address.
    #[test]
    fn the_oldest_of_an_address_goes_at_its_bound() {
        let t0 = Instant::now();
        let mut a = Admission::new(limits(100, 4));
        let attackers: Vec<u64> = (0..4).map(|i| a.admit(ip(1), t0, i).0).collect();
        let (client, shed) = a.admit(ip(1), t0, 100);
        assert_eq!(shed, vec![0], "the oldest attacker is shed");
        assert!(!a.holds(attackers[0]));
        a.head_done(client);
        let mut total_shed = 0;
        for i in 0..1000 {
            total_shed += a.admit(ip(1), t0, 1000 + i).1.len();
        }
        assert_eq!(total_shed, 999, "the first fills the bound, every other sheds one");
        assert!(a.holds(client), "a serving connection is not shed");
        assert_eq!(a.reading(), 4);
        // Another address is untouched by the flood.
        let (other, shed) = a.admit(ip(2), t0, 7);
        assert!(shed.is_empty() && a.holds(other));
    }

    #[test]
    fn the_busiest_address_pays_at_the_total_bound() {
        let t0 = Instant::now();
        let mut a = Admission::new(limits(6, 6));
        let (lone, _) = a.admit(ip(2), t0, 0); // the oldest of all
        for i in 1..6 {
            assert!(a.admit(ip(1), t0, i).1.is_empty());
        }
        assert_eq!(a.reading(), 6);
        let (_, shed) = a.admit(ip(3), t0, 10);
        assert_eq!(shed, vec![1], "the oldest of the address with the most");
        assert!(a.holds(lone));
        assert_eq!(a.reading(), 6);
        // Keep-alive connections coming back to reading obey the bound too.
        let (k, _) = a.admit(ip(4), t0, 20);
        a.head_done(k);
        a.admit(ip(4), t0, 21);
        let shed = a.answer_done(k, t0);
        assert_eq!(shed.len(), 1);
        assert_eq!(a.reading(), 6);
        assert_eq!(a.shed_oldest(), Some(0), "out of descriptors: the oldest of all");
        assert_eq!(a.reading(), 5);
    }
}
