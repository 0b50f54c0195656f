//! One generic [`Channel`] per stream of the table, instantiated for each typed handle.

use crate::blackbox::BlackBox;
use crate::recorder::{RecordError, Recordable, Recorder, StreamCounts};
use cell_runtime::node::CellNode;
use cell_runtime::ports::{Every, PortOpenError};
use shared_types::streams::{self, Stream, StreamSpec};
use std::io::{Seek, Write};

pub use shared_types::for_each_stream;

/// The streams the typed instantiation covers (a test keeps it equal to `STREAMS`).
pub fn typed_streams() -> Vec<&'static StreamSpec> {
    let mut out = Vec::new();
    macro_rules! push {
        ($h:ident) => {
            out.push(streams::$h.spec)
        };
    }
    for_each_stream!(push);
    out
}

/// One sample on its way to the writer thread: its stream and its payload in whole 8-byte
/// words (aligned for every payload).
pub struct QueuedSample {
    /// The stream.
    pub spec: &'static StreamSpec,
    /// The payload, padded to whole words.
    pub words: Vec<u64>,
}

impl QueuedSample {
    /// The payload bytes.
    pub fn bytes(&self) -> &[u8] {
        &bytemuck::cast_slice(&self.words)[..self.spec.payload_bytes]
    }
}

/// Where the tap's samples go: the queue to the continuous recording's writer thread, the
/// black box, or both.
pub struct Sinks<'a> {
    /// The continuous recording's queue.
    pub recording: Option<&'a std::sync::mpsc::SyncSender<QueuedSample>>,
    /// The black box.
    pub blackbox: Option<&'a mut BlackBox>,
}

impl Sinks<'_> {
    fn take<T: Recordable>(
        &mut self,
        spec: &'static StreamSpec,
        sample: &T,
    ) -> Result<(), RecordError> {
        if let Some(b) = self.blackbox.as_deref_mut() {
            b.push(spec, sample);
        }
        if let Some(queue) = self.recording {
            let bytes = bytemuck::bytes_of(sample);
            let mut words = vec![0u64; bytes.len().div_ceil(8)];
            bytemuck::cast_slice_mut::<u64, u8>(&mut words)[..bytes.len()].copy_from_slice(bytes);
            // A closed queue: the writer stopped on an error, which it returns when joined.
            queue
                .send(QueuedSample { spec, words })
                .map_err(|_| RecordError::WriterGone)?;
        }
        Ok(())
    }
}

/// Adds the raw channel of the stream `spec` names to `recorder`, with its payload type.
pub fn add_stream_by_spec<W: Write + Seek>(
    recorder: &mut Recorder<W>,
    spec: &'static StreamSpec,
) -> Result<(), RecordError> {
    macro_rules! add {
        ($h:ident) => {
            if spec.name == streams::$h.spec.name {
                return add_typed(recorder, &streams::$h);
            }
        };
    }
    for_each_stream!(add);
    Err(RecordError::UnknownStream(spec.name))
}

fn add_typed<T: Recordable, W: Write + Seek>(
    recorder: &mut Recorder<W>,
    stream: &Stream<T>,
) -> Result<(), RecordError> {
    recorder.add_stream::<T>(stream.spec).map(|_| ())
}

/// Records one sample of the stream `spec` names from its payload bytes (8-byte aligned,
/// exactly the payload's size), as the typed path would.
pub fn record_bytes<W: Write + Seek>(
    recorder: &mut Recorder<W>,
    spec: &'static StreamSpec,
    bytes: &[u8],
) -> Result<(), RecordError> {
    macro_rules! rec {
        ($h:ident) => {
            if spec.name == streams::$h.spec.name {
                return record_typed(recorder, &streams::$h, bytes);
            }
        };
    }
    for_each_stream!(rec);
    Err(RecordError::UnknownStream(spec.name))
}

fn record_typed<T: Recordable, W: Write + Seek>(
    recorder: &mut Recorder<W>,
    stream: &Stream<T>,
    bytes: &[u8],
) -> Result<(), RecordError> {
    let sample: &T = bytemuck::try_from_bytes(bytes).map_err(|_| RecordError::LayoutMismatch {
        stream: stream.spec.name,
        type_name: (stream.spec.type_name)(),
        size: bytes.len(),
        layout: T::LAYOUT.type_name,
    })?;
    recorder.record(stream.spec, sample)
}

/// A recorded stream of any payload type.
pub trait AnyChannel {
    /// The stream.
    fn spec(&self) -> &'static StreamSpec;
    /// Hands every pending sample to the sinks; returns how many.
    fn poll(&mut self, now_ns: u64, sinks: &mut Sinks<'_>) -> Result<usize, RecordError>;
    /// What the reader counted so far.
    fn counts(&self) -> StreamCounts;
}

/// Every sample of one stream, into its raw channel.
pub struct Channel<T: Recordable> {
    reader: Every<T>,
}

impl<T: Recordable> Channel<T> {
    /// Subscribes to `stream` and adds its raw channel to `recorder`, if any.
    pub fn open<W: Write + Seek>(
        node: &CellNode,
        stream: &Stream<T>,
        recorder: Option<&mut Recorder<W>>,
    ) -> Result<Channel<T>, ChannelOpenError> {
        if let Some(recorder) = recorder {
            recorder.add_stream::<T>(stream.spec)?;
        }
        Ok(Channel {
            reader: node.every(stream)?,
        })
    }
}

impl<T: Recordable> AnyChannel for Channel<T> {
    fn spec(&self) -> &'static StreamSpec {
        self.reader.spec()
    }

    fn poll(&mut self, now_ns: u64, sinks: &mut Sinks<'_>) -> Result<usize, RecordError> {
        let spec = self.reader.spec();
        let mut failed = None;
        let n = self.reader.drain(now_ns, |sample| {
            if failed.is_none() {
                failed = sinks.take(spec, sample).err();
            }
        });
        failed.map_or(Ok(n), Err)
    }

    fn counts(&self) -> StreamCounts {
        let c = self.reader.counters();
        StreamCounts {
            received: c.received,
            skipped: c.skipped,
            invalid: c.invalid,
            out_of_order: c.out_of_order,
            publisher_changes: c.publisher_changes,
        }
    }
}

/// Why a stream could not be tapped.
#[derive(Debug, thiserror::Error)]
pub enum ChannelOpenError {
    /// The subscriber could not be opened.
    #[error(transparent)]
    Port(#[from] PortOpenError),
    /// The raw channel could not be added.
    #[error(transparent)]
    Record(#[from] RecordError),
}

/// Opens a channel for every stream `selected` accepts, in table order, with its raw
/// channel in `recorder` if there is one.
pub fn open_channels<W: Write + Seek>(
    node: &CellNode,
    mut recorder: Option<&mut Recorder<W>>,
    selected: &dyn Fn(&str) -> bool,
) -> Result<Vec<Box<dyn AnyChannel>>, ChannelOpenError> {
    let mut out: Vec<Box<dyn AnyChannel>> = Vec::new();
    macro_rules! open {
        ($h:ident) => {
            if selected(streams::$h.spec.name) {
                let r = recorder.as_deref_mut();
                out.push(Box::new(Channel::open(node, &streams::$h, r)?));
            }
        };
    }
    for_each_stream!(open);
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_typed_list_covers_every_stream_of_the_table() {
        let typed: Vec<&str> = typed_streams().iter().map(|s| s.name).collect();
        let table: Vec<&str> = streams::STREAMS.iter().map(|s| s.name).collect();
        assert_eq!(typed, table);
    }

    #[test]
    fn every_handle_has_the_layout_of_its_payload() {
        fn check<T: Recordable>(stream: &Stream<T>) {
            assert_eq!((stream.spec.type_name)(), T::LAYOUT.type_name);
            assert_eq!(stream.spec.payload_bytes, T::LAYOUT.size);
        }
        macro_rules! c {
            ($h:ident) => {
                check(&streams::$h)
            };
        }
        for_each_stream!(c);
    }
}
