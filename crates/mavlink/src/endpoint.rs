//! The one grammar of link endpoints, for `--connect`, `--out`, `--gcs`, `--companion` and the
//! daemon's `link.connect`:
//!
//! | text | meaning |
//! |---|---|
//! | `udpin:HOST:PORT` | bind there, answer every peer that sends to us |
//! | `udpout:HOST:PORT` | send there from an ephemeral port, answer whoever replies |
//! | `tcpin:HOST:PORT` | listen there for TCP clients |
//! | `tcp:HOST:PORT` or `tcpout:HOST:PORT` | connect as a TCP client |
//! | `serial:DEVICE:BAUD` | a serial port, e.g. `serial:/dev/ttyAMA0:921600` |
//!
//! As in the mavlink crate and pymavlink, with MAVSDK's `udpin://HOST:PORT` spelling accepted
//! too. `HOST` may be a name; it is resolved once, here, so a bad name fails at start-up with the
//! text that holds it. Which kinds a program can serve is the program's business (the SITL serves
//! UDP and `tcpin`, the daemon connects with UDP, `tcp` and serial); parsing accepts them all.

use std::fmt;
use std::net::{SocketAddr, ToSocketAddrs};
use std::str::FromStr;

/// The grammar, for error messages and help texts.
pub const GRAMMAR: &str =
    "udpin:HOST:PORT, udpout:HOST:PORT, tcpin:HOST:PORT, tcp:HOST:PORT or serial:DEVICE:BAUD";

/// Why an endpoint text does not parse; each names the text.
#[derive(Debug, thiserror::Error)]
pub enum EndpointError {
    /// No `scheme:` prefix.
    #[error("endpoint {text:?}: missing scheme (expected {GRAMMAR})")]
    MissingScheme {
        /// The text given.
        text: String,
    },
    /// A scheme we do not know.
    #[error("endpoint {text:?}: unknown scheme {scheme:?} (expected {GRAMMAR})")]
    UnknownScheme {
        /// The text given.
        text: String,
        /// Its scheme.
        scheme: String,
    },
    /// `HOST:PORT` did not resolve (no port, a bad port, an unknown host).
    #[error("endpoint {text:?}: cannot resolve {address:?} as HOST:PORT: {source}")]
    Resolve {
        /// The text given.
        text: String,
        /// The `HOST:PORT` part.
        address: String,
        /// The resolver's error.
        #[source]
        source: std::io::Error,
    },
    /// `HOST:PORT` resolved to nothing.
    #[error("endpoint {text:?}: {address:?} resolves to no address")]
    NoAddress {
        /// The text given.
        text: String,
        /// The `HOST:PORT` part.
        address: String,
    },
    /// `serial:` without `DEVICE:BAUD`.
    #[error("endpoint {text:?}: expected serial:DEVICE:BAUD, e.g. serial:/dev/ttyAMA0:921600")]
    SerialForm {
        /// The text given.
        text: String,
    },
    /// The baud rate is not a positive number.
    #[error("endpoint {text:?}: baud {baud:?} is not a positive number: {source}")]
    Baud {
        /// The text given.
        text: String,
        /// The baud part.
        baud: String,
        /// The parse error (zero is reported as a parse error of a non-zero integer).
        #[source]
        source: std::num::ParseIntError,
    },
}

/// Where a link listens, sends or connects (see the module docs for the grammar).
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Endpoint {
    /// `udpin:HOST:PORT`: bind there, answer every peer that sends to us.
    UdpIn(SocketAddr),
    /// `udpout:HOST:PORT`: send to that address from an ephemeral port, answer whoever replies
    /// (ArduPilot SITL's outputs behave so; a client listening with `udpin:` connects).
    UdpOut(SocketAddr),
    /// `tcpin:HOST:PORT`: listen there and serve every client that connects (ArduPilot's SITL
    /// serves TCP 5760).
    TcpIn(SocketAddr),
    /// `tcp:HOST:PORT` (or `tcpout:`): connect to a TCP server.
    TcpOut(SocketAddr),
    /// `serial:DEVICE:BAUD`.
    Serial {
        /// The device path (it may hold `:`; the baud is after the last one).
        device: String,
        /// Bits per second.
        baud: u32,
    },
}

impl Endpoint {
    /// The socket address, for the network kinds.
    pub fn socket_addr(&self) -> Option<SocketAddr> {
        match self {
            Self::UdpIn(a) | Self::UdpOut(a) | Self::TcpIn(a) | Self::TcpOut(a) => Some(*a),
            Self::Serial { .. } => None,
        }
    }

    /// Whether it is one of the UDP kinds.
    pub fn is_udp(&self) -> bool {
        matches!(self, Self::UdpIn(_) | Self::UdpOut(_))
    }
}

fn resolve(text: &str, address: &str) -> Result<SocketAddr, EndpointError> {
    address
        .to_socket_addrs()
        .map_err(|source| EndpointError::Resolve {
            text: text.to_string(),
            address: address.to_string(),
            source,
        })?
        .next()
        .ok_or_else(|| EndpointError::NoAddress {
            text: text.to_string(),
            address: address.to_string(),
        })
}

impl FromStr for Endpoint {
    type Err = EndpointError;

    fn from_str(text: &str) -> Result<Self, Self::Err> {
        let (scheme, rest) = text
            .split_once(':')
            .ok_or_else(|| EndpointError::MissingScheme {
                text: text.to_string(),
            })?;
        // MAVSDK writes `udpin://HOST:PORT`.
        let rest = rest.strip_prefix("//").unwrap_or(rest);
        match scheme {
            "udpin" => resolve(text, rest).map(Self::UdpIn),
            "udpout" => resolve(text, rest).map(Self::UdpOut),
            "tcpin" => resolve(text, rest).map(Self::TcpIn),
            "tcp" | "tcpout" => resolve(text, rest).map(Self::TcpOut),
            "serial" => {
                let (device, baud) = rest
                    .rsplit_once(':')
                    .filter(|(d, _)| !d.is_empty())
                    .ok_or_else(|| EndpointError::SerialForm {
                        text: text.to_string(),
                    })?;
                let baud = baud
                    .parse::<std::num::NonZeroU32>()
                    .map_err(|source| EndpointError::Baud {
                        text: text.to_string(),
                        baud: baud.to_string(),
                        source,
                    })?
                    .get();
                Ok(Self::Serial {
                    device: device.to_string(),
                    baud,
                })
            }
            other => Err(EndpointError::UnknownScheme {
                text: text.to_string(),
                scheme: other.to_string(),
            }),
        }
    }
}

impl fmt::Display for Endpoint {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::UdpIn(a) => write!(f, "udpin:{a}"),
            Self::UdpOut(a) => write!(f, "udpout:{a}"),
            Self::TcpIn(a) => write!(f, "tcpin:{a}"),
            Self::TcpOut(a) => write!(f, "tcp:{a}"),
            Self::Serial { device, baud } => write!(f, "serial:{device}:{baud}"),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(s: &str) -> Endpoint {
        s.parse().unwrap_or_else(|e| panic!("{s}: {e}"))
    }

    fn error(s: &str) -> String {
        s.parse::<Endpoint>().unwrap_err().to_string()
    }

    #[test]
    fn every_kind_parses_and_prints_back() {
        let a = SocketAddr::from(([127, 0, 0, 1], 14550));
        assert_eq!(parse("udpin:127.0.0.1:14550"), Endpoint::UdpIn(a));
        assert_eq!(parse("udpout://127.0.0.1:14550"), Endpoint::UdpOut(a));
        assert_eq!(parse("tcpin:127.0.0.1:14550"), Endpoint::TcpIn(a));
        assert_eq!(parse("tcp:127.0.0.1:14550"), Endpoint::TcpOut(a));
        assert_eq!(parse("tcpout:127.0.0.1:14550"), Endpoint::TcpOut(a));
        assert_eq!(
            parse("serial:/dev/ttyAMA0:921600"),
            Endpoint::Serial {
                device: "/dev/ttyAMA0".into(),
                baud: 921_600
            }
        );
        assert_eq!(parse("udpin:localhost:0").socket_addr().unwrap().port(), 0);
        for s in [
            "udpin:127.0.0.1:14550",
            "udpout:127.0.0.1:14550",
            "tcpin:[::1]:5760",
            "tcp:127.0.0.1:5760",
            "serial:/dev/serial/by-id/usb-x:if00:57600",
        ] {
            assert_eq!(parse(&parse(s).to_string()), parse(s), "{s}");
        }
        assert!(parse("udpout:127.0.0.1:1").is_udp() && !parse("tcp:127.0.0.1:1").is_udp());
    }

    #[test]
    fn errors_name_the_text_and_what_is_wrong() {
        let e = error("127.0.0.1:14550");
        assert!(
            e.contains("\"127.0.0.1:14550\"") && e.contains("unknown scheme"),
            "{e}"
        );
        let e = error("udp:127.0.0.1:1");
        assert!(
            e.contains("\"udp:127.0.0.1:1\"") && e.contains("\"udp\""),
            "{e}"
        );
        let e = error("nothing");
        assert!(
            e.contains("\"nothing\"") && e.contains("missing scheme"),
            "{e}"
        );
        let e = error("udpin:127.0.0.1");
        assert!(
            e.contains("udpin:127.0.0.1") && e.contains("HOST:PORT"),
            "{e}"
        );
        let e = error("udpin:127.0.0.1:99999");
        assert!(e.contains("99999"), "{e}");
        let e = error("serial:/dev/ttyUSB0");
        assert!(e.contains("serial:DEVICE:BAUD"), "{e}");
        let e = error("serial:/dev/ttyUSB0:fast");
        assert!(e.contains("\"fast\"") && e.contains("baud"), "{e}");
        assert!(error("serial:/dev/ttyUSB0:0").contains("\"0\""));
        assert!(error("serial::57600").contains("serial:DEVICE:BAUD"));
        // The source is kept, not flattened into the message only.
        let err = "serial:/dev/x:fast".parse::<Endpoint>().unwrap_err();
        assert!(std::error::Error::source(&err).is_some());
    }
}
