//! Loss and reordering detection from the per-stream sequence numbers.

/// What one received sequence number says about the stream.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SeqCheck {
    /// The next one expected.
    InOrder,
    /// `missing` messages before this one never arrived (counted as lost).
    Gap { missing: u64 },
    /// Not newer than the last one seen: a duplicate, a late arrival, or a restarted sender.
    Reordered,
}

/// Counts lost and reordered messages of one stream (one sender, sequence 1, 2, 3, ...).
///
/// Every receiver has one and feeds it each accepted message; `Health::gaps_seen` reports the
/// sum. A strict counter expects sequence 1 first, so messages lost before the first arrival
/// count too; a late-joining observer (a dashboard bridge) uses [`GapCounter::joining`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct GapCounter {
    last: Option<u64>,
    strict_start: bool,
    received: u64,
    lost: u64,
    reordered: u64,
}

impl Default for GapCounter {
    fn default() -> Self {
        Self::new()
    }
}

impl GapCounter {
    /// A counter that expects the stream from sequence 1.
    pub const fn new() -> Self {
        Self {
            last: None,
            strict_start: true,
            received: 0,
            lost: 0,
            reordered: 0,
        }
    }

    /// A counter that takes the first sequence number it sees as the start.
    pub const fn joining() -> Self {
        Self {
            strict_start: false,
            ..Self::new()
        }
    }

    /// Records one received sequence number.
    pub fn observe(&mut self, seq: u64) -> SeqCheck {
        self.received += 1;
        let expected = match self.last {
            Some(last) => last.saturating_add(1),
            None if self.strict_start => 1,
            None => seq,
        };
        if seq == expected {
            self.last = Some(seq);
            SeqCheck::InOrder
        } else if seq > expected {
            let missing = seq - expected;
            self.lost += missing;
            self.last = Some(seq);
            SeqCheck::Gap { missing }
        } else {
            self.reordered += 1;
            SeqCheck::Reordered
        }
    }

    /// Messages accepted so far.
    pub fn received(&self) -> u64 {
        self.received
    }

    /// Messages that never arrived (sum of the forward jumps).
    pub fn lost(&self) -> u64 {
        self.lost
    }

    /// Messages that arrived not newer than one already seen.
    pub fn reordered(&self) -> u64 {
        self.reordered
    }

    /// `lost + reordered`: zero for a perfect stream.
    pub fn gaps(&self) -> u64 {
        self.lost + self.reordered
    }

    /// The highest sequence number seen, `None` before the first message.
    pub fn last_seq(&self) -> Option<u64> {
        self.last
    }
}

/// The gaps of a stream whose sender may be replaced: a restarted process (a valve, or a
/// resumed scheduler) is a new sender whose sequence starts at 1 again. A sequence 1 after
/// others starts a new count; the gaps of the earlier senders are kept.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SenderGaps {
    current: GapCounter,
    earlier: u64,
}

impl SenderGaps {
    /// From sequence 1 ([`GapCounter::new`]), or from the first number seen for a receiver that
    /// joins a stream under way ([`GapCounter::joining`]).
    pub const fn new(joining: bool) -> Self {
        Self {
            current: if joining {
                GapCounter::joining()
            } else {
                GapCounter::new()
            },
            earlier: 0,
        }
    }

    /// Records one received sequence number.
    pub fn observe(&mut self, seq: u64) -> SeqCheck {
        if seq == 1 && self.current.last_seq().is_some() {
            self.earlier += self.current.gaps();
            self.current = GapCounter::new();
        }
        self.current.observe(seq)
    }

    /// Lost and reordered messages over every sender so far.
    pub fn gaps(&self) -> u64 {
        self.earlier + self.current.gaps()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_replaced_sender_starts_a_new_count_and_keeps_the_old_gaps() {
        let mut g = SenderGaps::new(false);
        g.observe(1);
        g.observe(3);
        assert_eq!(g.gaps(), 1);
        assert_eq!(g.observe(1), SeqCheck::InOrder);
        g.observe(3);
        // The new sender lost its sequence 2; the old one's loss stays counted.
        assert_eq!(g.gaps(), 2);
        let mut joined = SenderGaps::new(true);
        assert_eq!(joined.observe(40), SeqCheck::InOrder);
        assert_eq!(joined.gaps(), 0);
    }

    #[test]
    fn counts_gaps_and_reorders() {
        let mut g = GapCounter::new();
        assert_eq!(g.observe(1), SeqCheck::InOrder);
        assert_eq!(g.observe(2), SeqCheck::InOrder);
        assert_eq!(g.observe(5), SeqCheck::Gap { missing: 2 });
        assert_eq!(g.observe(4), SeqCheck::Reordered);
        assert_eq!(g.observe(5), SeqCheck::Reordered);
        assert_eq!(g.observe(6), SeqCheck::InOrder);
        assert_eq!((g.received(), g.lost(), g.reordered()), (6, 2, 2));
        assert_eq!(g.last_seq(), Some(6));
    }

    #[test]
    fn strict_start_counts_a_missing_beginning() {
        let mut g = GapCounter::new();
        assert_eq!(g.observe(3), SeqCheck::Gap { missing: 2 });
        let mut j = GapCounter::joining();
        assert_eq!(j.observe(3), SeqCheck::InOrder);
        assert_eq!(j.gaps(), 0);
    }
}
