//! Golden layout of the wire messages: sizes, alignments, field offsets and the bytes of two
//! messages. A failure here means the wire format changed: bump `WIRE_VERSION`, update the
//! golden values, and rebuild every process together.

use core::mem::{align_of, offset_of, size_of};

use camless_bus::{
    CrankState, EpochAck, Header, Health, MessageKind, Ping, TraceBatch, TraceSample, ValveCommand,
    ValveEvent, MAGIC, WIRE_VERSION,
};

#[test]
fn wire_version_and_magic() {
    assert_eq!(WIRE_VERSION, 3);
    assert_eq!(MAGIC.to_le_bytes(), *b"CMLB");
    let tags = [
        (MessageKind::CrankState, 1),
        (MessageKind::ValveCommand, 2),
        (MessageKind::ValveEvent, 3),
        (MessageKind::EpochAck, 4),
        (MessageKind::TraceBatch, 5),
        (MessageKind::Health, 6),
        (MessageKind::Ping, 7),
    ];
    for (kind, tag) in tags {
        assert_eq!(kind.tag(), tag, "{kind:?}");
        assert_eq!(MessageKind::from_tag(tag), Some(kind));
    }
    assert_eq!(MessageKind::from_tag(0), None);
    assert_eq!(MessageKind::from_tag(8), None);
}

/// `(size, align)` and `[(field, offset)]` of one type, checked against the compiler.
macro_rules! layout {
    ($ty:ty, $size:expr, $align:expr, [$($field:ident = $off:expr),* $(,)?]) => {{
        assert_eq!(size_of::<$ty>(), $size, "size_of {}", stringify!($ty));
        assert_eq!(align_of::<$ty>(), $align, "align_of {}", stringify!($ty));
        $(assert_eq!(
            offset_of!($ty, $field),
            $off,
            "offset of {}.{}",
            stringify!($ty),
            stringify!($field)
        );)*
    }};
}

#[test]
fn sizes_alignments_and_offsets() {
    layout!(
        Header,
        24,
        8,
        [magic = 0, version = 4, kind = 8, reserved = 12, seq = 16]
    );
    layout!(
        CrankState,
        72,
        8,
        [
            header = 0,
            time_s = 24,
            angle_deg = 32,
            rpm = 40,
            granted_until_s = 48,
            cycle = 56,
            flags = 64,
            reserved = 68,
        ]
    );
    layout!(
        ValveCommand,
        88,
        8,
        [
            header = 0,
            cycle = 24,
            issue_deg = 32,
            open_deg = 40,
            close_deg = 48,
            tdc_deg = 56,
            gas_force_n = 64,
            gas_tau_s = 72,
            valve_index = 80,
            flags = 84,
        ]
    );
    layout!(
        ValveEvent,
        152,
        8,
        [
            header = 0,
            cycle = 24,
            target_deg = 32,
            command_s = 40,
            command_deg = 48,
            depart_deg = 56,
            touch_deg = 64,
            actual_deg = 72,
            timing_error_deg = 80,
            release_delay_ms = 88,
            transition_ms = 96,
            contact_velocity_mps = 104,
            energy_j = 112,
            gas_force_n = 120,
            valve_index = 128,
            kind = 132,
            reserved = 133,
            valid = 136,
            failures = 140,
            flags = 144,
            reserved2 = 148,
        ]
    );
    layout!(
        EpochAck,
        56,
        8,
        [
            header = 0,
            ack_until_s = 24,
            last_event_seq = 32,
            last_trace_seq = 40,
            valve_index = 48,
            reserved = 52,
        ]
    );
    layout!(
        TraceSample,
        40,
        8,
        [
            t_s = 0,
            position_m = 8,
            est_velocity_mps = 16,
            current_a = 24,
            voltage_v = 32,
        ]
    );
    assert_eq!(TraceBatch::CAPACITY, 64);
    layout!(
        TraceBatch,
        2600,
        8,
        [
            header = 0,
            cycle = 24,
            valve_index = 32,
            count = 36,
            samples = 40
        ]
    );
    layout!(
        Health,
        80,
        8,
        [
            header = 0,
            heartbeat_s = 24,
            missed_deadlines = 32,
            gaps_seen = 40,
            last_seq_seen = 48,
            last_cycle = 56,
            process_id = 64,
            valve_index = 68,
            state = 72,
            reserved = 73,
        ]
    );
    layout!(Ping, 32, 8, [header = 0, value = 24]);
}

/// A message's bytes assembled from its fields at their compiler offsets (safe code: each
/// field's little-endian bytes written at `offset_of!`). Panics if two fields overlap or a
/// byte is left uncovered, so the golden bytes below are also a proof of no implicit padding.
struct Bytes {
    buf: Vec<u8>,
    covered: Vec<bool>,
}

impl Bytes {
    fn new(size: usize) -> Self {
        Self {
            buf: vec![0; size],
            covered: vec![false; size],
        }
    }

    fn put(&mut self, offset: usize, bytes: &[u8]) {
        for (i, b) in bytes.iter().enumerate() {
            assert!(
                !self.covered[offset + i],
                "byte {} written twice",
                offset + i
            );
            self.buf[offset + i] = *b;
            self.covered[offset + i] = true;
        }
    }

    fn header(&mut self, base: usize, h: &Header) {
        self.put(base + offset_of!(Header, magic), &h.magic.to_le_bytes());
        self.put(base + offset_of!(Header, version), &h.version.to_le_bytes());
        self.put(base + offset_of!(Header, kind), &h.kind.to_le_bytes());
        self.put(
            base + offset_of!(Header, reserved),
            &h.reserved.to_le_bytes(),
        );
        self.put(base + offset_of!(Header, seq), &h.seq.to_le_bytes());
    }

    fn hex(&self) -> String {
        assert!(self.covered.iter().all(|&c| c), "uncovered (padding) bytes");
        self.buf.iter().map(|b| format!("{b:02x}")).collect()
    }
}

macro_rules! put {
    ($bytes:ident, $ty:ty, $msg:ident . $field:ident) => {
        $bytes.put(offset_of!($ty, $field), &$msg.$field.to_le_bytes())
    };
}

#[test]
fn valve_command_golden_bytes() {
    let msg = ValveCommand {
        header: Header {
            seq: 7,
            ..Header::new(MessageKind::ValveCommand)
        },
        cycle: 42,
        issue_deg: 360.0,
        open_deg: 1.5,
        close_deg: -2.0,
        tdc_deg: 0.0,
        gas_force_n: 1000.0,
        gas_tau_s: 0.25,
        valve_index: 3,
        flags: ValveCommand::GAS | ValveCommand::DEGRADED,
    };
    let mut b = Bytes::new(size_of::<ValveCommand>());
    b.header(offset_of!(ValveCommand, header), &msg.header);
    put!(b, ValveCommand, msg.cycle);
    put!(b, ValveCommand, msg.issue_deg);
    put!(b, ValveCommand, msg.open_deg);
    put!(b, ValveCommand, msg.close_deg);
    put!(b, ValveCommand, msg.tdc_deg);
    put!(b, ValveCommand, msg.gas_force_n);
    put!(b, ValveCommand, msg.gas_tau_s);
    put!(b, ValveCommand, msg.valve_index);
    put!(b, ValveCommand, msg.flags);
    let expected = [
        "434d4c42",         // magic "CMLB"
        "03000000",         // version 3
        "02000000",         // kind ValveCommand
        "00000000",         // reserved
        "0700000000000000", // seq 7
        "2a00000000000000", // cycle 42
        "0000000000807640", // issue_deg 360.0
        "000000000000f83f", // open_deg 1.5
        "00000000000000c0", // close_deg -2.0
        "0000000000000000", // tdc_deg 0.0
        "0000000000408f40", // gas_force_n 1000.0
        "000000000000d03f", // gas_tau_s 0.25
        "03000000",         // valve_index 3
        "14000000",         // flags GAS | DEGRADED
    ]
    .concat();
    assert_eq!(b.hex(), expected);
}

#[test]
fn epoch_ack_golden_bytes() {
    let msg = EpochAck {
        header: Header {
            seq: 9,
            ..Header::new(MessageKind::EpochAck)
        },
        ack_until_s: 0.0125,
        last_event_seq: 5,
        last_trace_seq: 6,
        valve_index: 31,
        reserved: 0,
    };
    let mut b = Bytes::new(size_of::<EpochAck>());
    b.header(offset_of!(EpochAck, header), &msg.header);
    put!(b, EpochAck, msg.ack_until_s);
    put!(b, EpochAck, msg.last_event_seq);
    put!(b, EpochAck, msg.last_trace_seq);
    put!(b, EpochAck, msg.valve_index);
    put!(b, EpochAck, msg.reserved);
    let expected = [
        "434d4c42",
        "03000000",
        "04000000", // kind EpochAck
        "00000000",
        "0900000000000000", // seq 9
        "9a9999999999893f", // ack_until_s 0.0125
        "0500000000000000", // last_event_seq 5
        "0600000000000000", // last_trace_seq 6
        "1f000000",         // valve_index 31
        "00000000",
    ]
    .concat();
    assert_eq!(b.hex(), expected);
}

#[test]
fn defaults_carry_their_own_header() {
    assert_eq!(
        CrankState::default().header,
        Header::new(MessageKind::CrankState)
    );
    assert_eq!(
        ValveCommand::default().header,
        Header::new(MessageKind::ValveCommand)
    );
    assert_eq!(
        ValveEvent::default().header,
        Header::new(MessageKind::ValveEvent)
    );
    assert_eq!(
        EpochAck::default().header,
        Header::new(MessageKind::EpochAck)
    );
    assert_eq!(
        TraceBatch::default().header,
        Header::new(MessageKind::TraceBatch)
    );
    assert_eq!(Health::default().header, Header::new(MessageKind::Health));
    assert_eq!(Ping::default().header, Header::new(MessageKind::Ping));
}
