#!/usr/bin/env bash
# Certificates for a cell network's mutual TLS, with openssl (README "Securing a cell").
#
#   make-certs.sh DIR ca [CA-NAME]      the cell's CA: DIR/ca.pem (give it to every node) and
#                                       DIR/ca.key (keep it off the cell; it signs identities)
#   make-certs.sh DIR NAME [SAN ...]    an identity: DIR/NAME.pem and DIR/NAME.key, signed by
#                                       DIR/ca.*, common name NAME (the name the access-control
#                                       policy knows it by), and NAME plus any SANs given
#                                       (DNS:host.example, IP:10.0.0.5) as its host names
#
# Example: the CA, the recorder (reached as recorder.cell.local), the nodes.
#   make-certs.sh certs ca "bin-cell-3 CA"
#   make-certs.sh certs recorder DNS:recorder.cell.local
#   for n in wrist-camera bin-camera robot cell-controller monitor; do make-certs.sh certs "$n"; done
set -euo pipefail
if [ $# -lt 2 ]; then
  sed -n '3,10p' "$0" | sed 's/^# \{0,1\}//' >&2
  exit 2
fi
dir=$1
name=$2
shift 2
umask 077
mkdir -p "$dir"
if [ "$name" = ca ]; then
  if [ -e "$dir/ca.key" ]; then
    echo "make-certs.sh: $dir/ca.key exists; a new CA would orphan every identity it signed" >&2
    exit 2
  fi
  openssl req -x509 -new -newkey ec -pkeyopt ec_paramgen_curve:P-256 -nodes -days 3650 \
    -subj "/CN=${1:-donkit cell CA}" -keyout "$dir/ca.key" -out "$dir/ca.pem" \
    -addext "basicConstraints=critical,CA:TRUE" -addext "keyUsage=critical,keyCertSign,cRLSign" 2>/dev/null
  chmod 644 "$dir/ca.pem"
  echo "$dir/ca.pem"
  exit 0
fi
case "$name" in
  *[!A-Za-z0-9._-]*) echo "make-certs.sh: name \`$name\`: use A-Z a-z 0-9 . _ -" >&2; exit 2 ;;
esac
if [ ! -e "$dir/ca.key" ]; then
  echo "make-certs.sh: no CA in $dir: run \`make-certs.sh $dir ca\` first" >&2
  exit 2
fi
sans="DNS:$name"
for s in "$@"; do sans="$sans,$s"; done
ext="$(mktemp)"
trap 'rm -f "$ext" "$dir/$name.csr"' EXIT
printf 'subjectAltName=%s\nbasicConstraints=critical,CA:FALSE\nkeyUsage=critical,digitalSignature\nextendedKeyUsage=serverAuth,clientAuth\n' \
  "$sans" >"$ext"
openssl req -new -newkey ec -pkeyopt ec_paramgen_curve:P-256 -nodes -subj "/CN=$name" \
  -keyout "$dir/$name.key" -out "$dir/$name.csr" 2>/dev/null
openssl x509 -req -in "$dir/$name.csr" -CA "$dir/ca.pem" -CAkey "$dir/ca.key" -CAcreateserial \
  -days 825 -sha256 -extfile "$ext" -out "$dir/$name.pem" 2>/dev/null
chmod 644 "$dir/$name.pem"
echo "$dir/$name.pem"
