#!/usr/bin/env bash
# ops/make_certs.sh DIR — a throwaway PKI for a TEST deployment of imrisk's zenoh bus.
#
# Needs the `openssl` command (OpenSSL 1.1.1 or 3.x). If it is missing:
#     apt-get install -y openssl
#
# Writes into DIR (created if needed; existing files are overwritten):
#     ca.pem, ca.key                     the test certificate authority (10 years, CA:TRUE)
#     <router>.pem, <router>.key         one per router: router, vessel-router, rov-router,
#                                        shore-router. SAN DNS:localhost, IP:127.0.0.1;
#                                        serverAuth + clientAuth (routers also dial each
#                                        other over tls/ and may present it for mTLS).
#     <identity>.pem, <identity>.key     one per client identity (CN = the identity):
#                                        perception, sim, predictor, recorder, vessel,
#                                        mission; clientAuth only.
#
# Keys are 2048-bit RSA in PKCS#8 PEM ("BEGIN PRIVATE KEY"), which rustls (zenoh's TLS)
# reads. The keys are written 0600 and are NOT protected by a pass phrase: this is for
# tests and bench setups. A real vessel uses its own CA and keeps keys off the repo.
# Extra identities: IDENTITIES="perception sim foo" ops/make_certs.sh DIR
set -euo pipefail

if [ $# -ne 1 ]; then
    echo "usage: $0 DIR" >&2
    exit 2
fi
command -v openssl >/dev/null 2>&1 || { echo "$0: openssl not found (apt-get install -y openssl)" >&2; exit 1; }

DIR=$1
ROUTERS=${ROUTERS:-"router vessel-router rov-router shore-router"}
IDENTITIES=${IDENTITIES:-"perception sim predictor recorder vessel mission"}
DAYS=${DAYS:-825}
mkdir -p "$DIR"
umask 077

openssl req -x509 -newkey rsa:2048 -nodes -sha256 -days 3650 \
    -keyout "$DIR/ca.key" -out "$DIR/ca.pem" -subj "/O=imrisk-test/CN=imrisk test CA" \
    -addext "basicConstraints=critical,CA:TRUE" \
    -addext "keyUsage=critical,keyCertSign,cRLSign" 2>/dev/null

# sign NAME EXTFILE: NAME.key + NAME.pem signed by the CA
sign() {
    local name=$1 ext=$2
    openssl req -newkey rsa:2048 -nodes -sha256 -keyout "$DIR/$name.key" -out "$DIR/$name.csr" \
        -subj "/O=imrisk-test/CN=$name" 2>/dev/null
    openssl x509 -req -in "$DIR/$name.csr" -CA "$DIR/ca.pem" -CAkey "$DIR/ca.key" -CAcreateserial \
        -days "$DAYS" -sha256 -out "$DIR/$name.pem" -extfile "$ext" 2>/dev/null
    rm -f "$DIR/$name.csr"
}

EXT_ROUTER=$(mktemp)
EXT_CLIENT=$(mktemp)
trap 'rm -f "$EXT_ROUTER" "$EXT_CLIENT"' EXIT
cat >"$EXT_ROUTER" <<'EOF'
basicConstraints=critical,CA:FALSE
keyUsage=critical,digitalSignature,keyEncipherment
extendedKeyUsage=serverAuth,clientAuth
subjectAltName=DNS:localhost,IP:127.0.0.1
EOF
cat >"$EXT_CLIENT" <<'EOF'
basicConstraints=critical,CA:FALSE
keyUsage=critical,digitalSignature,keyEncipherment
extendedKeyUsage=clientAuth
EOF

for r in $ROUTERS; do sign "$r" "$EXT_ROUTER"; done
for i in $IDENTITIES; do sign "$i" "$EXT_CLIENT"; done
rm -f "$DIR/ca.srl"
chmod 644 "$DIR"/*.pem
echo "test PKI in $DIR: ca.pem, routers: $ROUTERS; identities: $IDENTITIES"
