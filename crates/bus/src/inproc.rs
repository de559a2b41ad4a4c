//! The in-process transport: the same semantics as the iceoryx2 one (bounded receive buffers,
//! no overwrite, sequence numbers, header checks, wake-ups) over mutexes and condition
//! variables, for tests and for the single-process mode. Its endpoints are `Send`.

use std::any::Any;
use std::collections::{HashMap, VecDeque};
use std::sync::{Arc, Condvar, Mutex, MutexGuard, Weak};
use std::time::{Duration, Instant};

use crate::names::{Delivery, Fanout, Stream};
use crate::seq::GapCounter;
use crate::transport::{
    accept, deadline, BusConfig, ConfigError, OpenError, Receiver, RecvError, SendError, Sender,
    Sent, Transport, WaitError, WaitMode, Wake,
};
use crate::wire::{stamp, Message};

/// A poisoned lock only means another thread panicked while holding it; every critical
/// section here leaves the data consistent, so the data is used as it is.
fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|e| e.into_inner())
}

/// The wake-up of one endpoint: a counter bumped by every delivery to any of its receivers.
#[derive(Debug, Default)]
struct Doorbell {
    rings: Mutex<u64>,
    cv: Condvar,
}

impl Doorbell {
    fn ring(&self) {
        *lock(&self.rings) += 1;
        self.cv.notify_all();
    }

    fn current(&self) -> u64 {
        *lock(&self.rings)
    }

    /// Waits until the counter moves past `seen` or `until`; `true` if it moved.
    fn wait_past(&self, seen: u64, until: Instant) -> bool {
        let mut g = lock(&self.rings);
        loop {
            if *g != seen {
                return true;
            }
            let now = Instant::now();
            if now >= until {
                return false;
            }
            g = match self.cv.wait_timeout(g, until - now) {
                Ok((g, _)) => g,
                Err(e) => e.into_inner().0,
            };
        }
    }
}

#[derive(Debug)]
struct Queue<T> {
    items: Mutex<VecDeque<T>>,
    space: Condvar,
    capacity: usize,
    bell: Arc<Doorbell>,
}

trait Pending: Send + Sync {
    fn pending(&self) -> bool;
}

impl<T: Send> Pending for Queue<T> {
    fn pending(&self) -> bool {
        !lock(&self.items).is_empty()
    }
}

#[derive(Debug)]
struct Channel<T> {
    queues: Mutex<Vec<Arc<Queue<T>>>>,
    senders: Mutex<usize>,
    max_receivers: usize,
    max_senders: usize,
    capacity: usize,
}

#[derive(Debug)]
struct Entry {
    type_name: &'static str,
    channel: Arc<dyn Any + Send + Sync>,
}

/// The shared state of one in-process bus; clone it into every thread, then make one
/// [`InProcTransport`] per thread or role.
#[derive(Debug, Clone)]
pub struct InProcHub {
    config: BusConfig,
    channels: Arc<Mutex<HashMap<String, Entry>>>,
}

impl InProcHub {
    /// A new, empty bus (the prefix has no meaning here but is validated all the same).
    pub fn new(config: &BusConfig) -> Result<Self, ConfigError> {
        config.validate()?;
        Ok(Self {
            config: config.clone(),
            channels: Arc::default(),
        })
    }

    /// A new endpoint with its own wake-up.
    pub fn endpoint(&self) -> InProcTransport {
        InProcTransport {
            hub: self.clone(),
            bell: Arc::default(),
            watched: Mutex::default(),
        }
    }

    fn channel<T: Message>(&self, stream: &Stream<T>) -> Result<Arc<Channel<T>>, OpenError> {
        let mut map = lock(&self.channels);
        let name = stream.name();
        let type_name = T::KIND.name();
        let entry = map.entry(name.to_owned()).or_insert_with(|| {
            let (buffer, max_receivers) = sizes(&self.config, stream);
            Entry {
                type_name,
                channel: Arc::new(Channel::<T> {
                    queues: Mutex::default(),
                    senders: Mutex::new(0),
                    max_receivers,
                    max_senders: self.config.max_senders,
                    capacity: buffer,
                }),
            }
        });
        Arc::clone(&entry.channel)
            .downcast::<Channel<T>>()
            .map_err(|_| OpenError::Incompatible {
                stream: name.to_owned(),
                detail: format!(
                    "the stream carries {}, this endpoint asked for {type_name}",
                    entry.type_name
                ),
            })
    }
}

/// Receive buffer and receiver limit of a stream under `config`.
pub(crate) fn sizes<T: Message>(config: &BusConfig, stream: &Stream<T>) -> (usize, usize) {
    let buffer = match stream.delivery() {
        Delivery::Reliable => config.buffer,
        Delivery::Telemetry => config.telemetry_buffer,
    };
    let receivers = match stream.fanout() {
        Fanout::Few => config.max_receivers,
        Fanout::AllValves => config.crank_receivers,
    };
    (buffer, receivers)
}

/// One endpoint of an [`InProcHub`].
pub struct InProcTransport {
    hub: InProcHub,
    bell: Arc<Doorbell>,
    watched: Mutex<Vec<Weak<dyn Pending>>>,
}

impl core::fmt::Debug for InProcTransport {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("InProcTransport")
            .field("receivers", &lock(&self.watched).len())
            .finish_non_exhaustive()
    }
}

impl InProcTransport {
    fn any_pending(&self) -> bool {
        let mut watched = lock(&self.watched);
        watched.retain(|w| w.strong_count() > 0);
        watched
            .iter()
            .filter_map(Weak::upgrade)
            .any(|q| q.pending())
    }
}

impl Transport for InProcTransport {
    type Tx<T: Message> = InProcSender<T>;
    type Rx<T: Message> = InProcReceiver<T>;

    fn sender<T: Message>(&self, stream: &Stream<T>) -> Result<InProcSender<T>, OpenError> {
        let channel = self.hub.channel(stream)?;
        {
            let mut n = lock(&channel.senders);
            if *n >= channel.max_senders {
                return Err(OpenError::Port {
                    stream: stream.name().to_owned(),
                    detail: format!("the stream already has its {} senders", channel.max_senders),
                });
            }
            *n += 1;
        }
        Ok(InProcSender {
            channel,
            stream: stream.name().to_owned(),
            delivery: stream.delivery(),
            send_timeout: self.hub.config.send_timeout,
            seq: 0,
            dropped: 0,
        })
    }

    fn receiver<T: Message>(&self, stream: &Stream<T>) -> Result<InProcReceiver<T>, OpenError> {
        let channel = self.hub.channel(stream)?;
        let queue = Arc::new(Queue {
            items: Mutex::new(VecDeque::with_capacity(channel.capacity)),
            space: Condvar::new(),
            capacity: channel.capacity,
            bell: Arc::clone(&self.bell),
        });
        {
            let mut queues = lock(&channel.queues);
            if queues.len() >= channel.max_receivers {
                return Err(OpenError::Port {
                    stream: stream.name().to_owned(),
                    detail: format!(
                        "the stream already has its {} receivers",
                        channel.max_receivers
                    ),
                });
            }
            queues.push(Arc::clone(&queue));
        }
        let pending: Arc<dyn Pending> = queue.clone();
        lock(&self.watched).push(Arc::downgrade(&pending));
        Ok(InProcReceiver {
            channel,
            queue,
            stream: stream.name().to_owned(),
            mode: self.hub.config.wait_mode,
            gaps: GapCounter::new(),
        })
    }

    fn wait(&self, timeout: Duration) -> Result<Wake, WaitError> {
        let until = deadline(timeout);
        match self.hub.config.wait_mode {
            WaitMode::Spin => loop {
                if self.any_pending() {
                    return Ok(Wake::Ready);
                }
                if Instant::now() >= until {
                    return Ok(Wake::Timeout);
                }
                std::hint::spin_loop();
            },
            WaitMode::WaitSet => {
                // Read the bell before looking at the queues: a delivery after the look rings
                // past `seen`, so no wake-up is lost.
                let seen = self.bell.current();
                if self.any_pending() {
                    return Ok(Wake::Ready);
                }
                Ok(if self.bell.wait_past(seen, until) {
                    Wake::Ready
                } else {
                    Wake::Timeout
                })
            }
        }
    }
}

/// Sender of an in-process stream.
#[derive(Debug)]
pub struct InProcSender<T> {
    channel: Arc<Channel<T>>,
    stream: String,
    delivery: Delivery,
    send_timeout: Duration,
    seq: u64,
    dropped: u64,
}

impl<T> Drop for InProcSender<T> {
    fn drop(&mut self) {
        let mut n = lock(&self.channel.senders);
        *n = n.saturating_sub(1);
    }
}

impl<T: Message> Sender<T> for InProcSender<T> {
    fn send(&mut self, mut msg: T) -> Result<Sent, SendError> {
        self.seq += 1;
        stamp(&mut msg, self.seq);
        let queues: Vec<Arc<Queue<T>>> = lock(&self.channel.queues).clone();
        let until = deadline(self.send_timeout);
        let mut receivers = 0;
        let mut full = false;
        for q in &queues {
            let mut items = lock(&q.items);
            while items.len() >= q.capacity {
                let now = Instant::now();
                if self.delivery == Delivery::Telemetry || now >= until {
                    break;
                }
                items = match q.space.wait_timeout(items, until - now) {
                    Ok((g, _)) => g,
                    Err(e) => e.into_inner().0,
                };
            }
            if items.len() >= q.capacity {
                match self.delivery {
                    Delivery::Telemetry => self.dropped += 1,
                    Delivery::Reliable => full = true,
                }
                continue;
            }
            items.push_back(msg);
            drop(items);
            receivers += 1;
            q.bell.ring();
        }
        if full {
            return Err(SendError::Full {
                stream: self.stream.clone(),
                seq: self.seq,
                waited: self.send_timeout,
            });
        }
        Ok(Sent {
            seq: self.seq,
            receivers,
        })
    }

    fn last_seq(&self) -> u64 {
        self.seq
    }

    fn dropped(&self) -> u64 {
        self.dropped
    }

    fn receivers(&self) -> usize {
        lock(&self.channel.queues).len()
    }

    fn stream(&self) -> &str {
        &self.stream
    }
}

/// Receiver of an in-process stream.
#[derive(Debug)]
pub struct InProcReceiver<T> {
    channel: Arc<Channel<T>>,
    queue: Arc<Queue<T>>,
    stream: String,
    mode: WaitMode,
    gaps: GapCounter,
}

impl<T> Drop for InProcReceiver<T> {
    fn drop(&mut self) {
        lock(&self.channel.queues).retain(|q| !Arc::ptr_eq(q, &self.queue));
    }
}

impl<T: Message> InProcReceiver<T> {
    fn pop(&self) -> Option<T> {
        let msg = lock(&self.queue.items).pop_front();
        if msg.is_some() {
            self.queue.space.notify_all();
        }
        msg
    }
}

impl<T: Message> Receiver<T> for InProcReceiver<T> {
    fn try_recv(&mut self) -> Result<Option<T>, RecvError> {
        match self.pop() {
            Some(msg) => accept(&self.stream, &mut self.gaps, msg).map(Some),
            None => Ok(None),
        }
    }

    fn recv_timeout(&mut self, timeout: Duration) -> Result<Option<T>, RecvError> {
        let until = deadline(timeout);
        loop {
            let seen = self.queue.bell.current();
            if let Some(msg) = self.try_recv()? {
                return Ok(Some(msg));
            }
            match self.mode {
                WaitMode::Spin => {
                    if Instant::now() >= until {
                        return Ok(None);
                    }
                    std::hint::spin_loop();
                }
                WaitMode::WaitSet => {
                    if !self.queue.bell.wait_past(seen, until) {
                        return self.try_recv();
                    }
                }
            }
        }
    }

    fn gaps(&self) -> &GapCounter {
        &self.gaps
    }

    fn stream(&self) -> &str {
        &self.stream
    }
}
