//! A TraCI connection: a TCP socket that sends one message of commands and
//! reads back one message of answers, checking the status of every command.
//!
//! A round trip can carry many commands ([`Connection::exchange`]); the
//! answers are then read in the same order from the [`Response`].

use std::io::{ErrorKind, Read, Write};
use std::net::{SocketAddr, TcpStream};
use std::time::Duration;

use super::codec::{split_message, Reader, Status, SubscriptionResult, Value, Writer};
use super::constants as tc;
use super::error::{FatalError, Result, TraciError};

/// How to connect.
#[derive(Debug, Clone)]
pub struct ConnectOptions {
    /// How many times to try (sumo needs a moment to open its port).
    pub attempts: u32,
    /// Pause between attempts.
    pub retry_delay: Duration,
    /// Longest wait for an answer; `None` waits forever.
    pub read_timeout: Option<Duration>,
}

impl Default for ConnectOptions {
    fn default() -> Self {
        ConnectOptions {
            attempts: 100,
            retry_delay: Duration::from_millis(50),
            read_timeout: Some(Duration::from_secs(60)),
        }
    }
}

/// An open TraCI connection.
#[derive(Debug)]
pub struct Connection {
    stream: Option<TcpStream>,
    read_timeout: Option<Duration>,
    /// The last response message, reused between round trips.
    rx: Vec<u8>,
    /// The outgoing message, reused between round trips.
    tx: Vec<u8>,
}

fn io_fatal(context: &str, read_timeout: Option<Duration>, e: std::io::Error) -> TraciError {
    let context = context.to_string();
    TraciError::Fatal(match e.kind() {
        ErrorKind::WouldBlock | ErrorKind::TimedOut => FatalError::Timeout {
            timeout_s: read_timeout.map_or(0.0, |d| d.as_secs_f64()),
            context,
        },
        ErrorKind::UnexpectedEof
        | ErrorKind::ConnectionReset
        | ErrorKind::ConnectionAborted
        | ErrorKind::BrokenPipe => FatalError::Closed { context },
        _ => FatalError::Io { context, source: e },
    })
}

fn decode_fatal(context: &str) -> impl FnOnce(super::codec::DecodeError) -> TraciError + '_ {
    move |source| {
        TraciError::Fatal(FatalError::Decode {
            context: context.to_string(),
            source,
        })
    }
}

impl Connection {
    /// Connect to a TraCI server, retrying while it is not yet listening.
    /// `alive` is asked between attempts; when it returns an error (the
    /// server process exited), connecting stops with that error.
    pub fn connect_with<F>(addr: SocketAddr, opts: &ConnectOptions, mut alive: F) -> Result<Self>
    where
        F: FnMut() -> Result<()>,
    {
        let attempts = opts.attempts.max(1);
        let mut last_err = None;
        for attempt in 0..attempts {
            match TcpStream::connect(addr) {
                Ok(stream) => return Self::from_stream(stream, opts.read_timeout),
                Err(e) => last_err = Some(e),
            }
            alive()?;
            if attempt + 1 < attempts {
                std::thread::sleep(opts.retry_delay);
            }
        }
        Err(TraciError::Fatal(FatalError::Connect {
            addr: addr.to_string(),
            attempts,
            source: last_err.unwrap_or_else(|| std::io::Error::other("no attempt made")),
        }))
    }

    /// Connect to a TraCI server, retrying while it is not yet listening.
    pub fn connect(addr: SocketAddr, opts: &ConnectOptions) -> Result<Self> {
        Self::connect_with(addr, opts, || Ok(()))
    }

    fn from_stream(stream: TcpStream, read_timeout: Option<Duration>) -> Result<Self> {
        stream
            .set_nodelay(true)
            .map_err(|e| io_fatal("setting TCP_NODELAY", read_timeout, e))?;
        stream
            .set_read_timeout(read_timeout)
            .map_err(|e| io_fatal("setting the read timeout", read_timeout, e))?;
        Ok(Connection {
            stream: Some(stream),
            read_timeout,
            rx: Vec::with_capacity(64 * 1024),
            tx: Vec::with_capacity(4 * 1024),
        })
    }

    /// Change how long to wait for an answer.
    pub fn set_read_timeout(&mut self, timeout: Option<Duration>) -> Result<()> {
        self.read_timeout = timeout;
        let stream = self.stream.as_ref().ok_or(FatalError::AlreadyClosed)?;
        stream
            .set_read_timeout(timeout)
            .map_err(|e| io_fatal("setting the read timeout", timeout, e))
    }

    /// Send the commands in `commands` as one message and read the answer
    /// message. The returned [`Response`] reads the answers in order.
    pub fn exchange(&mut self, commands: &Writer) -> Result<Response<'_>> {
        let read_timeout = self.read_timeout;
        let Some(stream) = self.stream.as_mut() else {
            return Err(FatalError::AlreadyClosed.into());
        };
        let total = i32::try_from(commands.len() + 4).map_err(|_| {
            FatalError::Protocol(format!("a message of {} bytes is too long", commands.len()))
        })?;
        self.tx.clear();
        self.tx.extend_from_slice(&total.to_be_bytes());
        self.tx.extend_from_slice(commands.as_bytes());
        let sent = stream.write_all(&self.tx);
        if let Err(e) = sent {
            self.stream = None;
            return Err(io_fatal("sending a request", read_timeout, e));
        }
        let received = read_message(stream, &mut self.rx);
        if let Err(e) = received {
            self.stream = None;
            return Err(io_fatal("reading an answer", read_timeout, e));
        }
        let body = match split_message(&self.rx) {
            Ok(Some((body, _))) => body,
            Ok(None) => {
                self.stream = None;
                return Err(FatalError::Protocol("incomplete answer message".into()).into());
            }
            Err(e) => {
                self.stream = None;
                return Err(decode_fatal("answer framing")(e));
            }
        };
        Ok(Response {
            r: Reader::new(body),
        })
    }

    /// The getVersion handshake: `(api version, SUMO version string)`. A
    /// server speaking another API version than [`tc::TRACI_VERSION`] is a
    /// fatal [`FatalError::Version`]: commands and variables change between
    /// versions, so talking on would give wrong answers.
    pub fn handshake(&mut self) -> Result<(i32, String)> {
        let mut w = Writer::new();
        w.command(tc::CMD_GETVERSION, |_| Ok(()))?;
        let mut resp = self.exchange(&w)?;
        resp.status(tc::CMD_GETVERSION, "", 0)?;
        let (id, mut c) = resp.command("getVersion answer")?;
        if id != tc::CMD_GETVERSION {
            return Err(FatalError::Protocol(format!(
                "getVersion answered with command 0x{id:02x}"
            ))
            .into());
        }
        let ctx = "getVersion answer";
        let api = c.i32().map_err(decode_fatal(ctx))?;
        let version = c.string().map_err(decode_fatal(ctx))?;
        if api != tc::TRACI_VERSION {
            return Err(FatalError::Version {
                found: api,
                expected: tc::TRACI_VERSION,
                version,
            }
            .into());
        }
        Ok((api, version))
    }

    /// One get command: the typed value of `var` of `object`.
    pub fn get(&mut self, command_id: u8, var: u8, object: &str) -> Result<Value> {
        let mut w = Writer::new();
        w.get_command(command_id, var, object, None)?;
        let mut resp = self.exchange(&w)?;
        resp.get_answer(command_id, var, object)
    }

    /// One set command.
    pub fn set(&mut self, command_id: u8, var: u8, object: &str, value: &Value) -> Result<()> {
        let mut w = Writer::new();
        w.set_command(command_id, var, object, value)?;
        let mut resp = self.exchange(&w)?;
        resp.status(command_id, object, var)
    }

    /// Tell SUMO to end the simulation and close the socket.
    pub fn close(&mut self) -> Result<()> {
        if self.stream.is_none() {
            return Ok(());
        }
        let mut w = Writer::new();
        w.command(tc::CMD_CLOSE, |_| Ok(()))?;
        let result = self
            .exchange(&w)
            .and_then(|mut r| r.status(tc::CMD_CLOSE, "", 0));
        if let Some(s) = self.stream.take() {
            let _ = s.shutdown(std::net::Shutdown::Both);
        }
        result
    }

    /// The raw bytes of the last answer message (length prefix included),
    /// for capturing byte fixtures.
    pub fn last_answer(&self) -> &[u8] {
        &self.rx
    }

    /// True until the connection broke or was closed.
    pub fn is_open(&self) -> bool {
        self.stream.is_some()
    }
}

/// Read one whole message (length prefix included) into `buf`.
fn read_message(stream: &mut TcpStream, buf: &mut Vec<u8>) -> std::io::Result<()> {
    buf.clear();
    buf.resize(4, 0);
    stream.read_exact(&mut buf[..4])?;
    let total = i32::from_be_bytes([buf[0], buf[1], buf[2], buf[3]]);
    let total = usize::try_from(total)
        .ok()
        .filter(|t| *t >= 4 && *t <= 1 << 30)
        .ok_or_else(|| {
            std::io::Error::new(
                ErrorKind::InvalidData,
                format!("bad message length {total}"),
            )
        })?;
    buf.resize(total, 0);
    stream.read_exact(&mut buf[4..])
}

/// The answers to one message, read in the order the commands were sent.
#[derive(Debug)]
pub struct Response<'a> {
    r: Reader<'a>,
}

impl<'a> Response<'a> {
    /// Wrap raw answer bytes (without the 4-byte message length), e.g. a
    /// captured fixture.
    pub fn from_body(body: &'a [u8]) -> Self {
        Response {
            r: Reader::new(body),
        }
    }

    /// Read the status of the next command. A status for another command than
    /// `command_id` is fatal (the streams are out of step); an error status is
    /// a recoverable [`TraciError::Command`] naming the command and object.
    pub fn status(&mut self, command_id: u8, object: &str, var: u8) -> Result<()> {
        let Status {
            command_id: got,
            result,
            description,
        } = self.r.status().map_err(decode_fatal("status"))?;
        if got != command_id {
            return Err(FatalError::Protocol(format!(
                "expected the status of {} (0x{command_id:02x}), got one for 0x{got:02x}",
                tc::command_name(command_id)
            ))
            .into());
        }
        if result == tc::RTYPE_OK {
            return Ok(());
        }
        let message = if result == tc::RTYPE_NOTIMPLEMENTED {
            format!("not implemented: {description}")
        } else {
            description
        };
        Err(TraciError::Command {
            command: tc::command_name(command_id),
            var,
            object: object.to_string(),
            message,
        })
    }

    /// Read the next command block: `(id, reader over its content)`.
    pub fn command(&mut self, context: &str) -> Result<(u8, Reader<'a>)> {
        self.r.command().map_err(decode_fatal(context))
    }

    /// Read the status and the answer of a get command.
    pub fn get_answer(&mut self, command_id: u8, var: u8, object: &str) -> Result<Value> {
        self.status(command_id, object, var)?;
        let ctx = "get answer";
        let (id, mut c) = self.command(ctx)?;
        let got_var = c.u8().map_err(decode_fatal(ctx))?;
        let got_object = c.string().map_err(decode_fatal(ctx))?;
        if id != command_id.wrapping_add(tc::RESPONSE_OFFSET)
            || got_var != var
            || got_object != object
        {
            return Err(FatalError::Protocol(format!(
                "asked 0x{command_id:02x}/0x{var:02x} of '{object}', got an answer 0x{id:02x}/0x{got_var:02x} of '{got_object}'"
            ))
            .into());
        }
        c.value().map_err(decode_fatal(ctx))
    }

    /// Read a subscription result block.
    pub fn subscription(&mut self) -> Result<SubscriptionResult> {
        self.r
            .subscription_result()
            .map_err(decode_fatal("subscription result"))
    }

    /// Read a raw int (the subscription count after a simulation step).
    pub fn i32(&mut self) -> Result<i32> {
        self.r.i32().map_err(decode_fatal("int"))
    }

    /// True when every answer has been read.
    pub fn is_at_end(&self) -> bool {
        self.r.is_at_end()
    }
}
