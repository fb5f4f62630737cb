//! A small Server-Sent Events parser (the subset the job event stream uses:
//! `event:` and `data:` fields, comments, LF or CRLF line ends), fed with the
//! chunks of a response body as they arrive.

/// One event.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Event {
    /// The `event:` field (`message` when absent).
    pub event: String,
    /// The `data:` lines joined by `\n`.
    pub data: String,
}

/// Longest event accepted (the server's job events are a few hundred bytes).
pub const MAX_EVENT_BYTES: usize = 1 << 20;

/// Collects chunks and yields complete events.
#[derive(Debug, Default)]
pub struct Parser {
    buf: Vec<u8>,
}

impl Parser {
    /// Adds a chunk; returns the events it completed. `Err` when an event
    /// grows beyond [`MAX_EVENT_BYTES`].
    pub fn push(&mut self, chunk: &[u8]) -> Result<Vec<Event>, String> {
        self.buf.extend_from_slice(chunk);
        let mut events = Vec::new();
        while let Some((end, sep)) = find_blank_line(&self.buf) {
            let block: Vec<u8> = self.buf.drain(..end + sep).take(end).collect();
            if let Some(e) = parse_block(&String::from_utf8_lossy(&block)) {
                events.push(e);
            }
        }
        if self.buf.len() > MAX_EVENT_BYTES {
            return Err(format!("an event is longer than {MAX_EVENT_BYTES} bytes"));
        }
        Ok(events)
    }
}

/// Position and length of the first blank line (`\n\n` or `\r\n\r\n`).
fn find_blank_line(buf: &[u8]) -> Option<(usize, usize)> {
    let lf = buf.windows(2).position(|w| w == b"\n\n").map(|p| (p, 2));
    let crlf = buf.windows(4).position(|w| w == b"\r\n\r\n").map(|p| (p, 4));
    match (lf, crlf) {
        (Some(a), Some(b)) => Some(if a.0 <= b.0 { a } else { b }),
        (a, b) => a.or(b),
    }
}

fn parse_block(block: &str) -> Option<Event> {
    let mut event = None;
    let mut data: Vec<&str> = Vec::new();
    for line in block.lines() {
        let line = line.strip_suffix('\r').unwrap_or(line);
        if line.is_empty() || line.starts_with(':') {
            continue;
        }
        let (field, value) = line.split_once(':').unwrap_or((line, ""));
        let value = value.strip_prefix(' ').unwrap_or(value);
        match field {
            "event" => event = Some(value.to_string()),
            "data" => data.push(value),
            _ => {}
        }
    }
    if event.is_none() && data.is_empty() {
        return None;
    }
    Some(Event {
        event: event.unwrap_or_else(|| "message".into()),
        data: data.join("\n"),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn events_split_across_chunks() {
        let mut p = Parser::default();
        assert_eq!(p.push(b"event: job\ndata: {\"a\"").unwrap(), vec![]);
        let got = p
            .push(b":1}\n\n: keep-alive\n\nevent: job\r\ndata: x\r\ndata: y\r\n\r\n")
            .unwrap();
        assert_eq!(
            got,
            vec![
                Event {
                    event: "job".into(),
                    data: "{\"a\":1}".into()
                },
                Event {
                    event: "job".into(),
                    data: "x\ny".into()
                },
            ]
        );
        assert_eq!(
            p.push(b"data: plain\n\n").unwrap(),
            vec![Event {
                event: "message".into(),
                data: "plain".into()
            }]
        );
    }

    #[test]
    fn an_endless_event_is_refused() {
        let mut p = Parser::default();
        let r = p.push(&vec![b'a'; MAX_EVENT_BYTES + 1]);
        assert!(r.is_err());
    }
}
