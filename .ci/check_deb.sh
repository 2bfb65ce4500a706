#!/usr/bin/env bash
# Checks a rendezvous .deb: dpkg-deb -c lists what docs/deploy.md says it carries, the
# maintainer scripts are there, and (with --install, as root) it installs, its units pass
# `systemd-analyze verify` where they are installed, the service user exists, and it removes.
# usage: check_deb.sh PACKAGE.deb [--install]
set -euo pipefail
deb=$1
listing=$(dpkg-deb -c "$deb")
for path in ./usr/bin/rendezvous ./lib/systemd/system/rendezvous-uav.service \
    ./lib/systemd/system/rendezvous-usv.service ./etc/rendezvous/uav.toml \
    ./etc/rendezvous/usv.toml ./usr/share/doc/rendezvous/deploy.md; do
    grep -q " $path\$" <<<"$listing" || { echo "missing from $deb: $path"; exit 1; }
done
# No key is shipped: the keys are the user's to make.
if grep -q "\.key\$" <<<"$listing"; then echo "a key file in $deb"; exit 1; fi
control=$(dpkg-deb -I "$deb")
for script in postinst prerm postrm; do
    grep -q " $script " <<<"$control" || { echo "no $script in $deb"; exit 1; }
done
grep -q "/etc/rendezvous/uav.toml" <(dpkg-deb --ctrl-tarfile "$deb" | tar -xO ./conffiles)
echo "$deb: contents as documented ($(stat -c %s "$deb") bytes)"
if [ "${2:-}" = --install ]; then
    SUDO=$([ "$(id -u)" = 0 ] || echo sudo)
    $SUDO env DEBIAN_FRONTEND=noninteractive apt-get install -y -qq "$(realpath "$deb")" >/dev/null
    # verify exits 0 on an unknown key or a bad value (it only warns): any word from it fails.
    said=$(systemd-analyze verify /lib/systemd/system/rendezvous-uav.service \
        /lib/systemd/system/rendezvous-usv.service 2>&1)
    if [ -n "$said" ]; then echo "systemd-analyze verify: $said"; exit 1; fi
    getent passwd rendezvous >/dev/null
    /usr/bin/rendezvous --version
    $SUDO env DEBIAN_FRONTEND=noninteractive apt-get purge -y -qq rendezvous >/dev/null
    echo "$deb: installed, units verified, purged"
fi
