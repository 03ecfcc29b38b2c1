#!/usr/bin/env bash
# Test certificates and passwords for a local (or lab) bws deployment with security on.
#
#   bash config/zenoh/make-certs.sh DIR [HOST ...]
#   bash config/zenoh/make-certs.sh --names FILE DIR [HOST ...]
#
# With --names, the identities are the names in FILE (one per line: a fleet's logins, as
# `bws fleet acl --identities FILE` writes them, e.g. supervisor@bws-1, anna, front-desk)
# instead of the roles below; "router" and names starting with "console" get the hosts too.
#
# Writes into DIR (created, mode 700):
#   ca.pem, ca-key.pem                 a certificate authority for this deployment only
#   <name>.pem, <name>-key.pem         a certificate per identity, signed by the CA, with
#                                      CN = <name>: router, control-loop, supervisor, viewer,
#                                      therapist, io-node, console. The router's and the
#                                      console's also name localhost, 127.0.0.1 and every HOST
#                                      given (the router's address as the services will dial
#                                      it; the console's as the tablets' browsers will: its
#                                      certificate serves `bws console`'s HTTPS, [console.tls]).
#   <name>.password                    a random password per identity (the router's for
#                                      router-to-router links)
#   credentials.txt                    the router's user:password dictionary
#
# Zenoh then uses them for mutual TLS on every link (only holders of a CA-signed certificate
# connect at all), user/password authentication (each process logs in as its role), and the
# router's access-control rules by user name (config/zenoh/acl.json5). For production, issue
# certificates from your own PKI and keep DIR readable by the service accounts only.
set -euo pipefail
names_file=""
if [ "${1:-}" = "--names" ]; then
  [ $# -ge 3 ] || { echo "usage: $0 --names FILE DIR [HOST ...]" >&2; exit 2; }
  names_file="$(cd "$(dirname "$2")" && pwd)/$(basename "$2")"
  [ -r "$names_file" ] || { echo "$0: cannot read $2" >&2; exit 1; }
  shift 2
fi
[ $# -ge 1 ] || { echo "usage: $0 [--names FILE] DIR [HOST ...]" >&2; exit 2; }
command -v openssl >/dev/null || { echo "$0: openssl is needed (apt-get install openssl)" >&2; exit 1; }
dir="$1"; shift
hosts=("$@")
days=825
mkdir -p "$dir"
chmod 700 "$dir"
cd "$dir"
umask 077

openssl req -x509 -newkey rsa:2048 -nodes -sha256 -days "$days" \
  -keyout ca-key.pem -out ca.pem -subj "/CN=bws test CA" \
  -addext "basicConstraints=critical,CA:TRUE" -addext "keyUsage=critical,keyCertSign,cRLSign" \
  2>/dev/null

issue() {
  local name="$1" san="$2" ext
  ext="$(mktemp)"
  printf 'basicConstraints=critical,CA:FALSE\nkeyUsage=critical,digitalSignature,keyEncipherment\nextendedKeyUsage=serverAuth,clientAuth\nsubjectAltName=%s\n' "$san" > "$ext"
  openssl req -newkey rsa:2048 -nodes -sha256 -keyout "$name-key.pem" -out "$name.csr" \
    -subj "/CN=$name" 2>/dev/null
  openssl x509 -req -in "$name.csr" -CA ca.pem -CAkey ca-key.pem -CAcreateserial \
    -days "$days" -sha256 -extfile "$ext" -out "$name.pem" 2>/dev/null
  rm -f "$name.csr" "$ext"
}

san="DNS:localhost,IP:127.0.0.1"
for h in "${hosts[@]}"; do
  if [[ "$h" =~ ^[0-9.]+$ || "$h" == *:* ]]; then san+=",IP:$h"; else san+=",DNS:$h"; fi
done
issue router "$san"
: > credentials.txt
# The router's own login, for when it dials another router (zenoh.router_connect).
openssl rand -hex 24 > router.password
printf 'router:%s\n' "$(cat router.password)" >> credentials.txt
if [ -n "$names_file" ]; then
  mapfile -t names < <(grep -v '^[[:space:]]*$' "$names_file" | grep -vx router)
else
  names=(control-loop supervisor viewer therapist io-node console)
fi
for name in "${names[@]}"; do
  # A DNS name may not hold '@': the SAN is the name with '@' as '.', the CN the name itself.
  case "$name" in
    console*) issue "$name" "DNS:${name//@/.},$san" ;;
    *) issue "$name" "DNS:${name//@/.}" ;;
  esac
  openssl rand -hex 24 > "$name.password"
  printf '%s:%s\n' "$name" "$(cat "$name.password")" >> credentials.txt
done
rm -f ca.srl
echo "certificates and passwords for router and ${#names[@]} identities (${names[*]}) in $dir"
