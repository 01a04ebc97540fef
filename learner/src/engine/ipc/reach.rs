//! The address a remote actor gives `--connect`: a learner listening on every interface
//! (`tcp/0.0.0.0:7447`) is reached at one of this host's own addresses, not at 0.0.0.0.

use std::net::IpAddr;

/// The endpoint an actor on another host can connect to for the listen endpoint
/// `listen`, and the other addresses of this host it could use instead. An endpoint with
/// a named host, or one this host's addresses cannot be listed for, is given as it is.
pub fn connect_endpoint(listen: &str) -> (String, Vec<IpAddr>) {
    let Some((proto, addr)) = listen.split_once('/') else {
        return (listen.to_string(), Vec::new());
    };
    let Some((host, port)) = addr.rsplit_once(':') else {
        return (listen.to_string(), Vec::new());
    };
    let host = host.trim_start_matches('[').trim_end_matches(']');
    let Ok(ip) = host.parse::<IpAddr>() else {
        return (listen.to_string(), Vec::new());
    };
    if !ip.is_unspecified() {
        return (listen.to_string(), Vec::new());
    }
    let mut ours: Vec<IpAddr> = host_addresses()
        .into_iter()
        .filter(|a| a.is_ipv4() == ip.is_ipv4() || ip.is_ipv6())
        .collect();
    ours.sort_by_key(|a| (a.is_ipv6(), *a));
    ours.dedup();
    match ours.split_first() {
        Some((first, rest)) => (endpoint(proto, *first, port), rest.to_vec()),
        None => (listen.to_string(), Vec::new()),
    }
}

fn endpoint(proto: &str, ip: IpAddr, port: &str) -> String {
    match ip {
        IpAddr::V4(v4) => format!("{proto}/{v4}:{port}"),
        IpAddr::V6(v6) => format!("{proto}/[{v6}]:{port}"),
    }
}

/// This host's addresses other than loopback and link-local ones, as the kernel lists
/// them (empty if it cannot).
fn host_addresses() -> Vec<IpAddr> {
    let mut list: *mut libc::ifaddrs = std::ptr::null_mut();
    // SAFETY: getifaddrs fills `list` with a linked list it allocated, or fails.
    if unsafe { libc::getifaddrs(&mut list) } != 0 {
        return Vec::new();
    }
    let mut out = Vec::new();
    let mut at = list;
    while !at.is_null() {
        // SAFETY: `at` is a node of the list getifaddrs returned, not yet freed; its
        // address, when not null, points at a sockaddr of the family it names.
        let (next, ip) = unsafe {
            let node = &*at;
            let addr = node.ifa_addr;
            let ip = if addr.is_null() {
                None
            } else {
                match i32::from((*addr).sa_family) {
                    libc::AF_INET => {
                        let sin = &*addr.cast::<libc::sockaddr_in>();
                        Some(IpAddr::from(sin.sin_addr.s_addr.to_ne_bytes()))
                    }
                    libc::AF_INET6 => {
                        let sin6 = &*addr.cast::<libc::sockaddr_in6>();
                        Some(IpAddr::from(sin6.sin6_addr.s6_addr))
                    }
                    _ => None,
                }
            };
            (node.ifa_next, ip)
        };
        if let Some(ip) = ip.filter(|ip| !ip.is_loopback() && !link_local(ip)) {
            out.push(ip);
        }
        at = next;
    }
    // SAFETY: `list` came from getifaddrs and is freed once, after the last use.
    unsafe { libc::freeifaddrs(list) };
    out
}

fn link_local(ip: &IpAddr) -> bool {
    match ip {
        IpAddr::V4(v4) => v4.is_link_local(),
        IpAddr::V6(v6) => (v6.segments()[0] & 0xffc0) == 0xfe80,
    }
}

#[cfg(test)]
mod tests {
    use super::connect_endpoint;

    #[test]
    fn a_named_or_specific_host_is_given_as_it_is() {
        for e in [
            "tcp/10.1.2.3:7447",
            "quic/learner.lan:7447",
            "tcp/[fd00::1]:7447",
        ] {
            assert_eq!(connect_endpoint(e), (e.to_string(), Vec::new()));
        }
    }

    #[test]
    fn every_interface_is_replaced_by_one_of_this_hosts_addresses() {
        let (endpoint, others) = connect_endpoint("tcp/0.0.0.0:7447");
        assert!(
            endpoint.starts_with("tcp/") && endpoint.ends_with(":7447"),
            "{endpoint}"
        );
        assert!(
            !endpoint.contains("0.0.0.0") || others.is_empty(),
            "{endpoint}"
        );
        assert!(!endpoint.contains("127.0.0.1"), "{endpoint}");
        assert!(others.iter().all(|ip| ip.is_ipv4()), "{others:?}");
    }
}
