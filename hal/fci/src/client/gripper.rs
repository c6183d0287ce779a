//! `FciGripper`: the Franka Hand over its protocol version 3, behind the HAL's
//! `Gripper`, as libfranka's `Gripper`: each command blocks until the hand answers.

use crate::error::FciError;
use crate::net::{Datagrams, FramedTcp};
use crate::protocol::gripper::*;
use imagemanip_hal::arm::{check_grasp, check_width, Gripper, GripperError};
use imagemanip_hal::BackendError;
use std::net::{TcpStream, ToSocketAddrs};
use std::time::{Duration, Instant};

/// A move or grasp of the full stroke takes about 1 s at 0.1 m/s.
const MOTION_TIMEOUT: Duration = Duration::from_secs(10);

pub struct FciGripper {
    tcp: FramedTcp,
    udp: Datagrams<{ GRIPPER_STATE_SIZE + 1 }>,
    next_id: u32,
    request: [u8; MAX_REQUEST],
    state: GripperState,
    server_version: u16,
    pub malformed: u64,
}

impl FciGripper {
    pub fn connect(host: &str) -> Result<Self, FciError> {
        let addr = (host, COMMAND_PORT)
            .to_socket_addrs()
            .map_err(FciError::network(format!("gripper address {host}")))?
            .next()
            .ok_or_else(|| FciError::Usage(format!("gripper address {host}: no address")))?;
        let stream = TcpStream::connect_timeout(&addr, Duration::from_secs(5))
            .map_err(FciError::network(format!("connect to the Franka Hand at {addr}")))?;
        let udp = Datagrams::bind("0.0.0.0:0".parse().expect("address"))?;
        let udp_port = udp.socket.local_addr().map_err(FciError::network("UDP"))?.port();
        let mut g = Self {
            tcp: FramedTcp::new(stream, 6)?,
            udp,
            next_id: 0,
            request: [0; MAX_REQUEST],
            state: GripperState::default(),
            server_version: 0,
            malformed: 0,
        };
        let r = g.execute(Request::Connect(ConnectRequest { version: VERSION, udp_port }), Duration::from_secs(5))?;
        let robot = r.version.unwrap_or(0);
        if r.status != 0 || robot != VERSION {
            return Err(FciError::Version { server: "Franka Hand", robot, ours: VERSION });
        }
        g.server_version = robot;
        g.read_once()?;
        Ok(g)
    }

    pub fn server_version(&self) -> u16 {
        self.server_version
    }

    fn execute(&mut self, r: Request, timeout: Duration) -> Result<Response, FciError> {
        let id = self.next_id;
        self.next_id += 1;
        let n = r.encode(id, &mut self.request);
        self.tcp.send(&self.request[..n])?;
        let start = Instant::now();
        loop {
            let left = timeout.saturating_sub(start.elapsed());
            let frame = self.tcp.next(left)?.ok_or_else(|| {
                FciError::Timeout(format!("the Franka Hand did not answer {:?} within {timeout:?}", r.command()))
            })?;
            let resp = Response::decode(frame)?;
            if resp.command_id == id {
                return Ok(resp);
            }
        }
    }

    /// libfranka's `executeCommand`: Success true, Unsuccessful false, else an error.
    fn command(&mut self, r: Request) -> Result<bool, FciError> {
        let name = r.command();
        let resp = self.execute(r, MOTION_TIMEOUT)?;
        match Status::try_from(resp.status)? {
            Status::Success => Ok(true),
            Status::Unsuccessful => Ok(false),
            s => Err(FciError::Refused { command: command_name(name), status: format!("{s:?}") }),
        }
    }

    /// The newest state (drains what has queued, else waits up to 1 s).
    pub fn read_once(&mut self) -> Result<GripperState, FciError> {
        let mut got = false;
        let start = Instant::now();
        loop {
            let wait = if got { Duration::ZERO } else { Duration::from_secs(1).saturating_sub(start.elapsed()) };
            match self.udp.recv(wait)? {
                Some((n, _)) => match GripperState::decode(&self.udp.buf[..n]) {
                    Ok(s) => {
                        self.state = s;
                        got = true;
                    }
                    Err(_) => self.malformed += 1,
                },
                None if got => return Ok(self.state),
                None if start.elapsed() >= Duration::from_secs(1) => {
                    return Err(FciError::Timeout("no Franka Hand state for 1 s".into()))
                }
                None => {}
            }
        }
    }

    pub fn homing(&mut self) -> Result<bool, FciError> {
        self.command(Request::Homing)
    }

    pub fn stop(&mut self) -> Result<bool, FciError> {
        self.command(Request::Stop)
    }
}

fn command_name(c: Command) -> &'static str {
    match c {
        Command::Connect => "gripper Connect",
        Command::Homing => "gripper Homing",
        Command::Grasp => "gripper Grasp",
        Command::Move => "gripper Move",
        Command::Stop => "gripper Stop",
    }
}

fn backend(e: FciError) -> GripperError {
    GripperError::Backend(BackendError::new(e))
}

impl Gripper for FciGripper {
    fn move_to(&mut self, width: f64, speed: f64) -> Result<(), GripperError> {
        check_width(width)?;
        match self.command(Request::Move(MoveRequest { width, speed })).map_err(backend)? {
            true => Ok(()),
            false => Err(backend(FciError::GripperMoveFailed { width })),
        }
    }

    fn grasp(&mut self, width: f64, speed: f64, force: f64, epsilon: f64) -> Result<bool, GripperError> {
        check_grasp(width, force)?;
        let g = GraspRequest { width, epsilon_inner: epsilon, epsilon_outer: epsilon, speed, force };
        self.command(Request::Grasp(g)).map_err(backend)
    }

    fn width(&mut self) -> Result<f64, GripperError> {
        Ok(self.read_once().map_err(backend)?.width)
    }
}
