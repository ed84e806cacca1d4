//! A hostile client against a real `forage-sim` over real shared memory: random and mutated
//! action messages (every header field, lengths, flipped bytes, NaN and infinite values,
//! floods, garbage) never crash the server, and a good client (another process) is served
//! after each.

mod common;

use std::cell::RefCell;
use std::time::Duration;

use forage_ipc::protocol::{ActionLayout, Header, ALIGN};
use proptest::prelude::*;
use proptest::test_runner::{Config, RngAlgorithm, TestRng, TestRunner};

use common::process::{connect, run_name, serve_with, server_log, wait_for_log};

const ARENAS: usize = 2;

/// The 16 little-endian words of a [`Header`], in order.
const HEADER_WORDS: [&str; 16] = [
    "magic",
    "version",
    "kind",
    "arena_count",
    "height",
    "width",
    "step (low)",
    "step (high)",
    "pid",
    "reason",
    "detail",
    "part",
    "parts",
    "flags",
    "reserved",
    "reserved",
];

/// What the hostile client does to the action message a good client would send.
#[derive(Clone, Debug)]
enum Mutation {
    /// Header word `index` set to `value`.
    Word { index: usize, value: u32 },
    /// The message cut to `len` bytes (0 included).
    Truncate { len: usize },
    /// The message grown by `extra` bytes (the client's publisher cannot loan it).
    Extend { extra: usize },
    /// Byte `at` (of the whole message) xor `mask`.
    Flip { at: usize, mask: u8 },
    /// Action value `at` replaced.
    Value { at: usize, value: f32 },
    /// Random bytes instead of a message.
    Garbage(Vec<u8>),
    /// The good message `copies` times in a row, without waiting for answers.
    Flood { copies: usize },
}

fn mutation(len: usize) -> impl Strategy<Value = Mutation> {
    let word = prop_oneof![
        any::<u32>(),
        Just(0u32),
        Just(1),
        Just(2),
        Just(3),
        Just(5),
        Just(u32::MAX),
        Just(std::process::id()),
    ];
    let value = prop_oneof![
        Just(f32::NAN),
        Just(f32::INFINITY),
        Just(f32::NEG_INFINITY),
        Just(f32::MAX),
        Just(-1e30f32),
        any::<f32>(),
    ];
    prop_oneof![
        4 => (0..HEADER_WORDS.len(), word).prop_map(|(index, value)| Mutation::Word { index, value }),
        // Anywhere, and (more often) inside the actions, where a length the server did not
        // check would make it read past the message.
        1 => (0..len).prop_map(|len| Mutation::Truncate { len }),
        2 => (ALIGN..ALIGN + ARENAS * 12).prop_map(|len| Mutation::Truncate { len }),
        1 => (1..128usize).prop_map(|extra| Mutation::Extend { extra }),
        2 => (0..len, 1..=255u8).prop_map(|(at, mask)| Mutation::Flip { at, mask }),
        2 => (0..ARENAS * 3, value).prop_map(|(at, value)| Mutation::Value { at, value }),
        1 => proptest::collection::vec(any::<u8>(), 0..len).prop_map(Mutation::Garbage),
        1 => (2..40usize).prop_map(|copies| Mutation::Flood { copies }),
    ]
}

/// The action message a good client sends: `header` and small finite actions.
fn good_message(header: Header, len: usize) -> Vec<u8> {
    let mut bytes = vec![0u8; len];
    bytes[..ALIGN].copy_from_slice(bytemuck::bytes_of(&header));
    for (i, v) in bytes[ALIGN..][..ARENAS * 12]
        .chunks_exact_mut(4)
        .enumerate()
    {
        v.copy_from_slice(&(0.1 * i as f32).to_le_bytes());
    }
    bytes
}

fn mutated(m: &Mutation, header: Header, len: usize) -> Vec<u8> {
    let mut bytes = good_message(header, len);
    match m {
        Mutation::Word { index, value } => {
            bytes[4 * index..4 * index + 4].copy_from_slice(&value.to_le_bytes())
        }
        Mutation::Truncate { len } => bytes.truncate(*len),
        Mutation::Extend { extra } => bytes.resize(len + extra, 0xab),
        Mutation::Flip { at, mask } => bytes[*at] ^= mask,
        Mutation::Value { at, value } => {
            bytes[ALIGN + 4 * at..ALIGN + 4 * at + 4].copy_from_slice(&value.to_le_bytes())
        }
        Mutation::Garbage(garbage) => bytes.clone_from(garbage),
        Mutation::Flood { .. } => {}
    }
    bytes
}

#[test]
fn no_action_message_crashes_the_server_and_a_good_client_is_served_after_each() {
    let run = run_name("hostile");
    let server = RefCell::new(serve_with(&run, ARENAS, 0, &[]));
    let len = ActionLayout::new(ARENAS).len;
    // Seeded: a failure reproduces.
    let mut runner = TestRunner::new_with_rng(
        Config {
            cases: 64,
            failure_persistence: None,
            ..Config::default()
        },
        TestRng::deterministic_rng(RngAlgorithm::ChaCha),
    );
    let sent = RefCell::new(0usize);
    runner
        .run(&mutation(len), |m| {
            let mut hostile = connect(&run);
            let copies = match m {
                Mutation::Flood { copies } => copies,
                _ => 1,
            };
            for _ in 0..copies {
                // A message too long to loan, or a full buffer during a flood, fails here:
                // what matters is what reached the server.
                if hostile.send_raw(|h| mutated(&m, h, len)).is_ok() {
                    *sent.borrow_mut() += 1;
                }
            }
            // Leaves (a goodbye), whatever the server made of it.
            drop(hostile);
            let exited = server.borrow_mut().0.try_wait().unwrap();
            prop_assert!(
                exited.is_none(),
                "the server exited ({exited:?}) after {m:?}"
            );
            let mut good = connect(&run);
            for _ in 0..2 {
                good.send(&[[0.5, 0.0, 0.0]; ARENAS]).unwrap();
                let step = good.recv();
                prop_assert!(
                    step.is_ok(),
                    "after {m:?} a good client got {:?}",
                    step.err()
                );
            }
            Ok(())
        })
        .unwrap();
    assert!(*sent.borrow() >= 64, "only {} messages sent", sent.borrow());
    // Each refusal and each ignored message was logged with its reason.
    for needle in ["refused the client", "ignored"] {
        wait_for_log(&run, needle, Duration::from_secs(5)).unwrap_or_else(|| {
            panic!(
                "no {needle:?} in the server's log: {}",
                std::fs::read_to_string(server_log(&run)).unwrap_or_default()
            )
        });
    }
    let exited = server.borrow_mut().0.try_wait().unwrap();
    assert!(exited.is_none(), "the server exited: {exited:?}");
}
