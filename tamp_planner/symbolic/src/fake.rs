//! A fake [`StreamEvaluator`] for tests and benchmarks: it produces symbolic values and fails
//! on demand, so the adaptive loop can be exercised without geometry.

use std::collections::HashMap;

use crate::focused::{ObjRef, StreamCall, StreamEvaluator, StreamResult};
use crate::pddl::Stream;

/// A value made by [`FakeEvaluator`]: the stream, the input labels and the call index.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct FakeValue {
    /// The stream that produced it.
    pub stream: String,
    /// Which output of the stream (0-based).
    pub output: usize,
    /// A serial number (calls so far, over all streams).
    pub serial: u64,
}

/// Produces fresh [`FakeValue`]s for every stream, with configurable failures.
#[derive(Debug, Clone, Default)]
pub struct FakeEvaluator {
    /// Stream name → how many of its first calls (over all inputs) fail.
    pub fail_first: HashMap<String, u32>,
    /// Streams whose every call fails.
    pub always_fail: Vec<String>,
    /// Probability in [0, 1] that a call fails, drawn from the call's seed.
    pub failure_rate: f64,
    /// Stream name → number of outputs (from the stream declarations).
    pub outputs: HashMap<String, usize>,
    /// Every call made: (stream, input labels, call index, success).
    pub log: Vec<(String, Vec<String>, u32, bool)>,
    calls_per_stream: HashMap<String, u32>,
    serial: u64,
}

impl FakeEvaluator {
    /// An evaluator for `streams` whose calls all succeed.
    pub fn new(streams: &[Stream]) -> Self {
        Self {
            outputs: streams
                .iter()
                .map(|s| (s.name.clone(), s.outputs.len()))
                .collect(),
            ..Self::default()
        }
    }
    /// Calls made to `stream`.
    pub fn calls(&self, stream: &str) -> u32 {
        self.calls_per_stream.get(stream).copied().unwrap_or(0)
    }
}

impl StreamEvaluator for FakeEvaluator {
    type Value = FakeValue;

    fn evaluate(&mut self, call: &StreamCall<'_, FakeValue>) -> StreamResult<FakeValue> {
        let n = self
            .calls_per_stream
            .entry(call.stream.to_string())
            .or_insert(0);
        *n += 1;
        let nth = *n;
        let unit = (call.seed >> 11) as f64 / (1u64 << 53) as f64;
        let random_fail = unit < self.failure_rate;
        let fail = self.always_fail.iter().any(|s| s == call.stream)
            || self.fail_first.get(call.stream).is_some_and(|&f| nth <= f)
            || random_fail;
        let labels = call
            .inputs
            .iter()
            .map(|i| match i {
                ObjRef::Named(n) => n.to_string(),
                ObjRef::Value(v) => format!("{}:{}", v.stream, v.serial),
            })
            .collect();
        self.log
            .push((call.stream.to_string(), labels, call.call_index, !fail));
        if fail {
            return StreamResult::Failure;
        }
        let outputs = self.outputs.get(call.stream).copied().unwrap_or(0);
        let mut out = Vec::new();
        for output in 0..outputs {
            self.serial += 1;
            out.push(FakeValue {
                stream: call.stream.to_string(),
                output,
                serial: self.serial,
            });
        }
        StreamResult::Success(out)
    }
}
