//! The unix-socket credential: the peer's uid and gid from the kernel, `/etc/group` and
//! `/etc/passwd` read for its groups and name, and the role `[socket] groups` grants it.

use std::collections::BTreeMap;

use crate::service::types::Role;

/// One line of `/etc/group`: name, gid, members.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct GroupEntry {
    pub name: String,
    pub gid: u32,
    pub members: Vec<String>,
}

/// Parses `/etc/group`-format text.
pub fn parse_groups(text: &str) -> Vec<GroupEntry> {
    text.lines()
        .filter_map(|l| {
            let f: Vec<&str> = l.split(':').collect();
            let gid = f.get(2)?.parse().ok()?;
            Some(GroupEntry {
                name: f.first()?.to_string(),
                gid,
                members: f
                    .get(3)
                    .map(|m| {
                        m.split(',')
                            .filter(|s| !s.is_empty())
                            .map(str::to_owned)
                            .collect()
                    })
                    .unwrap_or_default(),
            })
        })
        .collect()
}

/// The user name of a uid in `/etc/passwd`-format text.
pub fn user_name(passwd: &str, uid: u32) -> Option<String> {
    passwd.lines().find_map(|l| {
        let f: Vec<&str> = l.split(':').collect();
        (f.get(2)?.parse::<u32>().ok()? == uid).then(|| f[0].to_string())
    })
}

/// `[socket] groups`: a group (by name, or by number) granted a role on the unix socket.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct GroupGrant {
    pub group: String,
    pub gid: u32,
    pub role: Role,
}

/// Resolves `[socket] groups` against `/etc/group`-format text: a number is a gid as it is; a
/// name must exist.
pub fn resolve_grants(
    groups: &BTreeMap<String, Role>,
    group_file: &str,
) -> Result<Vec<GroupGrant>, String> {
    let entries = parse_groups(group_file);
    groups
        .iter()
        .map(|(g, role)| {
            let gid = match g.parse::<u32>() {
                Ok(n) => n,
                Err(_) => entries
                    .iter()
                    .find(|e| &e.name == g)
                    .map(|e| e.gid)
                    .ok_or_else(|| format!("group `{g}` is not in /etc/group"))?,
            };
            Ok(GroupGrant {
                group: g.clone(),
                gid,
                role: *role,
            })
        })
        .collect()
}

/// The role of a unix-socket peer: the daemon's own uid operates; otherwise the highest role a
/// granted group gives (the peer's primary gid, or a group whose `/etc/group` line lists the
/// peer's user). `Err` says why the peer is refused.
pub fn unix_peer_role(
    peer: Option<(u32, u32)>,
    own_uid: u32,
    grants: &[GroupGrant],
    group_file: &str,
    passwd: &str,
) -> Result<(Role, String), String> {
    let Some((uid, gid)) = peer else {
        return Err(crate::service::refusal::peer_unknown());
    };
    if uid == own_uid {
        return Ok((Role::Operating, "the daemon's own uid".into()));
    }
    let user = user_name(passwd, uid);
    let entries = parse_groups(group_file);
    let member = |g: &GroupGrant| {
        g.gid == gid
            || user.as_ref().is_some_and(|u| {
                entries
                    .iter()
                    .any(|e| e.gid == g.gid && e.members.iter().any(|m| m == u))
            })
    };
    match grants.iter().filter(|g| member(g)).max_by_key(|g| g.role) {
        Some(g) => Ok((g.role, format!("group {} ({})", g.group, g.role.name()))),
        None => Err(crate::service::refusal::peer_not_granted(uid, own_uid)),
    }
}

/// How a unix peer is named in the audit: `uid 1000 (alice)`.
pub fn uid_name(uid: u32, passwd: &str) -> String {
    match user_name(passwd, uid) {
        Some(n) => format!("uid {uid} ({n})"),
        None => format!("uid {uid}"),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const GROUP: &str = "root:x:0:\nlab:x:1500:alice,bob\nshaker:x:1600:carol\n";
    const PASSWD: &str = "root:x:0:0::/root:/bin/sh\nalice:x:1001:1001::/h:/bin/sh\n\
                          carol:x:1003:1003::/h:/bin/sh\ndave:x:1004:1500::/h:/bin/sh\n";
    #[test]
    fn unix_peers_get_the_role_of_their_uid_or_a_granted_group() {
        let groups = BTreeMap::from([
            ("lab".to_string(), Role::Watching),
            ("shaker".to_string(), Role::Operating),
        ]);
        let g = resolve_grants(&groups, GROUP).unwrap();
        let role = |p| unix_peer_role(p, 1000, &g, GROUP, PASSWD).map(|r| r.0);
        assert_eq!(role(Some((1000, 1000))), Ok(Role::Operating));
        // alice is listed in lab; carol in shaker; dave's primary group is lab.
        assert_eq!(role(Some((1001, 1001))), Ok(Role::Watching));
        assert_eq!(role(Some((1003, 1003))), Ok(Role::Operating));
        assert_eq!(role(Some((1004, 1500))), Ok(Role::Watching));
        let e = role(Some((0, 0))).unwrap_err();
        assert!(e.contains("uid 0") && e.contains("[socket] groups"), "{e}");
        assert!(role(Some((1002, 1002))).is_err());
        assert!(role(None).is_err());
        // Without grants, only the daemon's uid.
        assert!(unix_peer_role(Some((1001, 1500)), 1000, &[], GROUP, PASSWD).is_err());
        let missing = BTreeMap::from([("nosuch".to_string(), Role::Watching)]);
        assert!(
            resolve_grants(&missing, GROUP)
                .unwrap_err()
                .contains("nosuch")
        );
        let by_number = BTreeMap::from([("4242".to_string(), Role::Watching)]);
        assert_eq!(resolve_grants(&by_number, GROUP).unwrap()[0].gid, 4242);
    }
}
