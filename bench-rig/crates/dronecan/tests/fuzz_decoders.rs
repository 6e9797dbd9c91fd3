//! A seeded mutation fuzzer for the two decoders that read untrusted bytes: the candump line
//! parser and the DroneCAN multi-frame reassembler (stable toolchain only, so no libFuzzer).
//! Each input starts from a valid line of a real bus capture and is mutated (bit flips, byte
//! overwrites, insertions, deletions, truncation, splicing); every parsed frame then goes
//! through one reassembler, so mutated streams reach its toggle, transfer-ID, CRC and
//! timeout paths. A panic anywhere fails the test. `FUZZ_ITERS` sets the count (default
//! 10⁷; `--ignored`: about a minute here).

use dronecan::{DEFAULT_TRANSFER_TIMEOUT_NS, Receiver, parse_candump_line};
use rand::{RngExt, SeedableRng};

/// Lines of a real run's capture: RawCommand (2 frames), ESC Status (3 frames), NodeStatus.
const SEEDS: [&str; 8] = [
    "(1700000000.000000) vcan0 0004060A#E80F407B82C020C0",
    "(1700000000.000100) vcan0 10040A14#4C80C0B05CC7CF00",
    "(1700000000.000200) vcan0 10040A14#25D5000C45AAC02F",
    "(1700000000.000300) vcan0 10040A14#0E4ADC7700C0FF40",
    "1801550A#64000000000000C3",
    "0004060A#E80F407B82C020C0",
    "(1.5) can0 10040A14#D5.0C.45 R",
    "(2) can0 0004060A#",
];

fn mutate(rng: &mut rand_pcg::Pcg64, line: &[u8], other: &[u8]) -> Vec<u8> {
    let mut b = line.to_vec();
    for _ in 0..rng.random_range(1..=4) {
        let n = b.len();
        match rng.random_range(0..7) {
            0 if n > 0 => {
                let i = rng.random_range(0..n);
                b[i] ^= 1 << rng.random_range(0..8);
            }
            1 if n > 0 => {
                let i = rng.random_range(0..n);
                b[i] = *b"0123456789ABCDEF#.() R\n\r\t".get(rng.random_range(0..26)).unwrap_or(&b'0');
            }
            2 => {
                let i = rng.random_range(0..=n);
                b.insert(i, rng.random());
            }
            3 if n > 0 => {
                b.remove(rng.random_range(0..n));
            }
            4 => b.truncate(rng.random_range(0..=n)),
            5 => {
                let cut = rng.random_range(0..=n);
                let from = rng.random_range(0..=other.len());
                b.truncate(cut);
                b.extend_from_slice(&other[from..]);
            }
            _ => {
                let i = rng.random_range(0..=n);
                let digits: Vec<u8> =
                    (0..rng.random_range(1..40)).map(|_| b"0123456789"[rng.random_range(0..10)]).collect();
                b.splice(i..i, digits);
            }
        }
    }
    b
}

#[test]
#[ignore = "fuzzing: 10^7 inputs, about a minute; run with --ignored (FUZZ_ITERS to change)"]
fn candump_parser_and_reassembler_never_panic() {
    let iters: u64 = std::env::var("FUZZ_ITERS").ok().and_then(|v| v.parse().ok()).unwrap_or(10_000_000);
    let mut rng = rand_pcg::Pcg64::seed_from_u64(0x6869_6c5f_6675_7a7a);
    let mut rx = Receiver::new(DEFAULT_TRANSFER_TIMEOUT_NS);
    let (mut parsed, mut transfers, mut clock) = (0u64, 0u64, 0u64);
    for k in 0..iters {
        let seed = SEEDS[(k % SEEDS.len() as u64) as usize].as_bytes();
        let other = SEEDS[rng.random_range(0..SEEDS.len())].as_bytes();
        // One input in eight goes through unchanged, so valid transfers keep completing.
        let input = if k % 8 == 0 { seed.to_vec() } else { mutate(&mut rng, seed, other) };
        if let Ok(line) = parse_candump_line(&String::from_utf8_lossy(&input)) {
            parsed += 1;
            clock = line.timestamp_ns.unwrap_or(clock.wrapping_add(1000));
            if let Ok(Some(_)) = rx.push(&line.frame, clock) {
                transfers += 1;
            }
        }
    }
    println!("{iters} inputs, {parsed} parsed as frames, {transfers} transfers completed, {:?}", rx.stats());
    assert!(parsed > iters / 10 && transfers > 0, "the mutations never reached the reassembler");
}
