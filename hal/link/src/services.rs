//! The services between the processes, each a publish-subscribe stream paired with an
//! event service for wake-ups (pub/sub alone never wakes a subscriber), with sizes set
//! explicitly and names under a prefix so that two instances can run side by side.
//! A receiver has a deadline: no sample within it means the peer is silent.

use crate::messages::{FrameHeader, LAYOUT};
use crate::received::{Checked, Malformed};
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use std::fmt::Debug;
use std::time::{Duration, Instant};

/// The frame stream's service: image bytes behind a [`FrameHeader`].
type FramePorts = iceoryx2::service::port_factory::publish_subscribe::PortFactory<Svc, [u8], FrameHeader>;

pub type Svc = ipc::Service;

#[derive(Debug, thiserror::Error)]
pub enum LinkError {
    #[error("link {service}: {what}")]
    Iceoryx { service: String, what: String },
    #[error("link {service}: malformed message dropped: {why}")]
    Malformed { service: &'static str, why: Malformed },
}

fn err(service: &str, e: impl Debug) -> LinkError {
    LinkError::Iceoryx { service: service.to_string(), what: format!("{e:?}") }
}

/// The streams and their sizes. `subscribers` bounds how many processes may listen
/// (the consumer, a monitor, a recorder); shared memory grows with it.
#[derive(Clone, Copy, Debug)]
pub struct StreamSpec {
    pub name: &'static str,
    pub subscribers: usize,
    /// Samples a subscriber queues before the oldest is overwritten.
    pub buffer: usize,
    /// Samples a late subscriber receives on connecting.
    pub history: usize,
    pub borrowed: usize,
}

pub const FRAMES: StreamSpec = StreamSpec { name: "camera/frames", subscribers: 2, buffer: 2, history: 0, borrowed: 1 };
/// The simulated camera device, which the camera process's `sim` backend reads.
pub const SIM_FRAMES: StreamSpec =
    StreamSpec { name: "sim/camera/frames", subscribers: 1, buffer: 2, history: 0, borrowed: 1 };
pub const STATE: StreamSpec = StreamSpec { name: "arm/state", subscribers: 4, buffer: 8, history: 1, borrowed: 2 };
pub const GOALS: StreamSpec = StreamSpec { name: "arm/goals", subscribers: 2, buffer: 8, history: 0, borrowed: 2 };
pub const STATUS: StreamSpec = StreamSpec { name: "arm/status", subscribers: 4, buffer: 16, history: 1, borrowed: 2 };
pub const SIM_STATE: StreamSpec =
    StreamSpec { name: "sim/robot/state", subscribers: 2, buffer: 4, history: 1, borrowed: 2 };
pub const SIM_COMMAND: StreamSpec =
    StreamSpec { name: "sim/robot/command", subscribers: 1, buffer: 4, history: 0, borrowed: 2 };
pub const SIM_GRIPPER: StreamSpec =
    StreamSpec { name: "sim/gripper/command", subscribers: 1, buffer: 4, history: 0, borrowed: 2 };
pub const SIM_GRIPPER_STATUS: StreamSpec =
    StreamSpec { name: "sim/gripper/status", subscribers: 2, buffer: 4, history: 1, borrowed: 2 };
pub const SIM_CONTROL: StreamSpec =
    StreamSpec { name: "sim/control", subscribers: 1, buffer: 4, history: 0, borrowed: 2 };
pub const SIM_REPORT: StreamSpec =
    StreamSpec { name: "sim/report", subscribers: 4, buffer: 4, history: 1, borrowed: 2 };
pub const HEARTBEAT: StreamSpec =
    StreamSpec { name: "runtime/heartbeat", subscribers: 2, buffer: 4, history: 1, borrowed: 2 };
pub const DECISIONS: StreamSpec =
    StreamSpec { name: "runtime/decisions", subscribers: 4, buffer: 8, history: 0, borrowed: 2 };

/// A process's handle on the links: its iceoryx2 node and the instance prefix.
pub struct Links {
    pub node: Node<Svc>,
    pub prefix: String,
}

impl Links {
    /// `prefix` separates instances ("imagemanip" by default); `process` names the node.
    pub fn new(prefix: &str, process: &str) -> Result<Self, LinkError> {
        // iceoryx2 warns that it runs on its default configuration: that is intended
        // (sizes are set per service). IOX2_LOG_LEVEL overrides.
        set_log_level_from_env_or(LogLevel::Error);
        let name: NodeName = format!("{prefix}/{process}").as_str().try_into().map_err(|e| err(process, e))?;
        let node = NodeBuilder::new()
            .name(&name)
            // The processes handle SIGTERM/SIGINT themselves (hold, then stop).
            .signal_handling_mode(SignalHandlingMode::Disabled)
            .create::<Svc>()
            .map_err(|e| err(process, e))?;
        // Resources of peers that died (SIGKILL) are removed here, so that a restarted
        // process needs no manual clean-up.
        let _ = node.try_cleanup_dead_nodes();
        Ok(Self { node, prefix: prefix.to_string() })
    }

    fn names(&self, s: &StreamSpec) -> Result<(ServiceName, ServiceName), LinkError> {
        let data = format!("{}/{}", self.prefix, s.name);
        let event = format!("{}/{}/event", self.prefix, s.name);
        Ok((
            data.as_str().try_into().map_err(|e| err(&data, e))?,
            event.as_str().try_into().map_err(|e| err(&event, e))?,
        ))
    }

    fn event(&self, name: &ServiceName) -> Result<iceoryx2::service::port_factory::event::PortFactory<Svc>, LinkError> {
        self.node
            .service_builder(name)
            .event()
            .max_notifiers(4)
            .max_listeners(8)
            .open_or_create()
            .map_err(|e| err(name.as_str(), e))
    }

    pub fn sender<T: Debug + Copy + ZeroCopySend + Default>(&self, s: &StreamSpec) -> Result<Sender<T>, LinkError> {
        let (data, event) = self.names(s)?;
        let svc = self.pubsub::<T>(s, &data)?;
        let publisher = svc.publisher_builder().max_loaned_samples(2).create().map_err(|e| err(s.name, e))?;
        let notifier = self.event(&event)?.notifier_builder().create().map_err(|e| err(s.name, e))?;
        Ok(Sender { publisher, notifier, name: s.name })
    }

    pub fn receiver<T: Debug + Copy + ZeroCopySend + Default + Checked>(
        &self,
        s: &StreamSpec,
    ) -> Result<Receiver<T>, LinkError> {
        let (data, event) = self.names(s)?;
        let svc = self.pubsub::<T>(s, &data)?;
        let subscriber = svc.subscriber_builder().create().map_err(|e| err(s.name, e))?;
        let listener = self.event(&event)?.listener_builder().create().map_err(|e| err(s.name, e))?;
        Ok(Receiver { subscriber, listener, name: s.name, last: Instant::now(), malformed: 0, rejected: None })
    }

    fn pubsub<T: Debug + Copy + ZeroCopySend>(
        &self,
        s: &StreamSpec,
        data: &ServiceName,
    ) -> Result<iceoryx2::service::port_factory::publish_subscribe::PortFactory<Svc, T, ()>, LinkError> {
        self.node
            .service_builder(data)
            .publish_subscribe::<T>()
            .max_publishers(2)
            .max_subscribers(s.subscribers)
            .subscriber_max_buffer_size(s.buffer)
            .history_size(s.history)
            .subscriber_max_borrowed_samples(s.borrowed)
            .enable_safe_overflow(true)
            .open_or_create()
            .map_err(|e| err(s.name, e))
    }

    fn frames(&self, spec: &StreamSpec) -> Result<(FramePorts, ServiceName), LinkError> {
        let (data, event) = self.names(spec)?;
        let svc = self
            .node
            .service_builder(&data)
            .publish_subscribe::<[u8]>()
            .user_header::<FrameHeader>()
            .max_publishers(1)
            .max_subscribers(spec.subscribers)
            .subscriber_max_buffer_size(spec.buffer)
            .history_size(spec.history)
            .subscriber_max_borrowed_samples(spec.borrowed)
            .enable_safe_overflow(true)
            .open_or_create()
            .map_err(|e| err(spec.name, e))?;
        Ok((svc, event))
    }

    /// The camera's side: frames of at most `max_bytes` pixels on `camera/frames`.
    pub fn frame_sender(&self, max_bytes: usize) -> Result<FrameSender, LinkError> {
        self.frame_sender_on(&FRAMES, max_bytes)
    }

    pub fn frame_receiver(&self) -> Result<FrameReceiver, LinkError> {
        self.frame_receiver_on(&FRAMES)
    }

    pub fn frame_sender_on(&self, spec: &StreamSpec, max_bytes: usize) -> Result<FrameSender, LinkError> {
        let (svc, event) = self.frames(spec)?;
        let publisher = svc
            .publisher_builder()
            .initial_max_slice_len(max_bytes)
            .max_loaned_samples(1)
            .create()
            .map_err(|e| err(spec.name, e))?;
        let notifier = self.event(&event)?.notifier_builder().create().map_err(|e| err(spec.name, e))?;
        Ok(FrameSender { publisher, notifier, sequence: 0, name: spec.name })
    }

    pub fn frame_receiver_on(&self, spec: &StreamSpec) -> Result<FrameReceiver, LinkError> {
        let (svc, event) = self.frames(spec)?;
        let subscriber = svc.subscriber_builder().create().map_err(|e| err(spec.name, e))?;
        let listener = self.event(&event)?.listener_builder().create().map_err(|e| err(spec.name, e))?;
        Ok(FrameReceiver { subscriber, listener, last: Instant::now(), name: spec.name })
    }
}

pub struct Sender<T: Debug + Copy + ZeroCopySend + 'static> {
    publisher: Publisher<Svc, T, ()>,
    notifier: Notifier<Svc>,
    name: &'static str,
}

impl<T: Debug + Copy + ZeroCopySend + 'static> Sender<T> {
    /// Publish `msg` (copied into a loaned sample) and wake the receivers.
    pub fn send(&self, msg: T) -> Result<(), LinkError> {
        let sample = self.publisher.loan_uninit().map_err(|e| err(self.name, e))?;
        sample.write_payload(msg).send().map_err(|e| err(self.name, e))?;
        self.notifier.notify().map_err(|e| err(self.name, e))?;
        Ok(())
    }

    /// Publish without waking anyone: for a receiver that busy-spins.
    pub fn send_quiet(&self, msg: T) -> Result<(), LinkError> {
        let sample = self.publisher.loan_uninit().map_err(|e| err(self.name, e))?;
        sample.write_payload(msg).send().map_err(|e| err(self.name, e))?;
        Ok(())
    }
}

/// What waiting on a stream gave.
#[derive(Debug, PartialEq)]
pub enum Wait<T> {
    Message(T),
    /// Nothing yet, within the deadline.
    Nothing,
    /// Nothing for longer than the deadline: the peer is silent.
    Silent(Duration),
}

/// A stream's receiving end. Each message is checked on receipt (`Checked`): a
/// malformed one is dropped, counted, and kept with its reason for the owner to report;
/// only well-formed messages count as the peer alive.
pub struct Receiver<T: Debug + Copy + ZeroCopySend + 'static> {
    subscriber: Subscriber<Svc, T, ()>,
    listener: Listener<Svc>,
    name: &'static str,
    last: Instant,
    malformed: u64,
    rejected: Option<(T, Malformed)>,
}

impl<T: Debug + Copy + ZeroCopySend + Default + Checked + 'static> Receiver<T> {
    /// The newest well-formed queued message, if any (older ones are dropped: state is a
    /// stream).
    pub fn latest(&mut self) -> Result<Option<T>, LinkError> {
        let mut out = None;
        while let Some(m) = self.next()? {
            out = Some(m);
        }
        Ok(out)
    }

    /// The next well-formed queued message in order, if any.
    // A fallible receive, not an `Iterator`: an error ends nothing.
    #[allow(clippy::should_implement_trait)]
    pub fn next(&mut self) -> Result<Option<T>, LinkError> {
        while let Some(s) = self.subscriber.receive().map_err(|e| err(self.name, e))? {
            let m = *s.payload();
            match m.check() {
                Ok(()) => {
                    self.last = Instant::now();
                    return Ok(Some(m));
                }
                Err(why) => {
                    self.malformed += 1;
                    self.rejected = Some((m, why));
                }
            }
        }
        Ok(None)
    }

    /// How many malformed messages were dropped so far.
    pub fn malformed(&self) -> u64 {
        self.malformed
    }

    /// The last malformed message dropped since this was last asked, and why.
    pub fn rejected(&mut self) -> Option<(T, Malformed)> {
        self.rejected.take()
    }

    /// Sleep until a message comes or `timeout` passes; then judge silence by `deadline`.
    pub fn wait(&mut self, timeout: Duration, deadline: Duration) -> Result<Wait<T>, LinkError> {
        if let Some(m) = self.next()? {
            return Ok(Wait::Message(m));
        }
        // A zero timeout polls (iceoryx2's timed_wait would not return at once).
        if timeout.is_zero() {
            self.listener.try_wait(|_| {}).map_err(|e| err(self.name, e))?;
        } else {
            self.listener.timed_wait(|_| {}, timeout).map_err(|e| err(self.name, e))?;
        }
        match self.next()? {
            Some(m) => Ok(Wait::Message(m)),
            None if self.last.elapsed() > deadline => Ok(Wait::Silent(self.last.elapsed())),
            None => Ok(Wait::Nothing),
        }
    }
}

pub struct FrameSender {
    publisher: Publisher<Svc, [u8], FrameHeader>,
    notifier: Notifier<Svc>,
    sequence: u64,
    name: &'static str,
}

impl FrameSender {
    /// Loan a frame of `len` bytes, let `fill` write the header and the pixels in
    /// place (no copy from a driver buffer), send it and wake the receivers.
    pub fn send_with(&mut self, len: usize, fill: impl FnOnce(&mut FrameHeader, &mut [u8])) -> Result<u64, LinkError> {
        let sent = self.send_if(len, |h, px| {
            fill(h, px);
            true
        })?;
        Ok(sent.expect("fill said send"))
    }

    /// As `send_with`, but `fill` may decline (a driver whose frame failed): the loaned
    /// sample goes back unsent and `None` is returned.
    pub fn send_if(
        &mut self,
        len: usize,
        fill: impl FnOnce(&mut FrameHeader, &mut [u8]) -> bool,
    ) -> Result<Option<u64>, LinkError> {
        let sample = self.publisher.loan_slice_uninit(len).map_err(|e| err(self.name, e))?;
        let mut sample = sample.write_from_fn(|_| 0u8);
        let mut header = FrameHeader { sequence: self.sequence + 1, ..FrameHeader::default() };
        if !fill(&mut header, sample.payload_mut()) {
            return Ok(None);
        }
        self.sequence += 1;
        header.layout = LAYOUT;
        header.pid = std::process::id();
        *sample.user_header_mut() = header;
        sample.send().map_err(|e| err(self.name, e))?;
        self.notifier.notify().map_err(|e| err(self.name, e))?;
        Ok(Some(self.sequence))
    }
}

pub struct FrameReceiver {
    subscriber: Subscriber<Svc, [u8], FrameHeader>,
    listener: Listener<Svc>,
    last: Instant,
    name: &'static str,
}

impl FrameReceiver {
    /// Wait up to `timeout` for a frame and hand it to `use_frame` (the pixels stay in
    /// shared memory). A malformed frame (`FrameHeader::check`) is an error the caller
    /// counts: a camera that sends them is not silent, and its frames are not used.
    pub fn wait_with<R>(
        &mut self,
        timeout: Duration,
        deadline: Duration,
        use_frame: impl FnOnce(&FrameHeader, &[u8]) -> R,
    ) -> Result<Wait<R>, LinkError> {
        let mut sample = self.subscriber.receive().map_err(|e| err(self.name, e))?;
        if sample.is_none() && !timeout.is_zero() {
            self.listener.timed_wait(|_| {}, timeout).map_err(|e| err(self.name, e))?;
            sample = self.subscriber.receive().map_err(|e| err(self.name, e))?;
        }
        let Some(s) = sample else {
            return Ok(if self.last.elapsed() > deadline { Wait::Silent(self.last.elapsed()) } else { Wait::Nothing });
        };
        self.last = Instant::now();
        let h = *s.user_header();
        let px = s.payload();
        if let Err(why) = h.check(px.len()) {
            return Err(LinkError::Malformed { service: self.name, why });
        }
        Ok(Wait::Message(use_frame(&h, px)))
    }
}
