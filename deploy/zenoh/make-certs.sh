#!/bin/sh
# Test/demo PKI for the TLS examples in this folder (never commit the output:
# it contains private keys). Usage:
#   deploy/zenoh/make-certs.sh [OUT_DIR] [CLIENT_CN ...]
# Writes OUT_DIR (default ./certs): ca.pem, router.pem/router-key.pem (CN
# "router", subjectAltName IP:127.0.0.1, DNS:localhost) and one
# <cn>.pem/<cn>-key.pem client certificate per CLIENT_CN (default: bench1
# monitor). For a real deployment use your organisation's CA and put the
# router's real address in its subjectAltName.
set -eu
out=${1:-certs}
[ $# -gt 0 ] && shift
clients=${*:-bench1 monitor}
mkdir -p "$out"
cd "$out"
umask 077
openssl req -x509 -newkey rsa:2048 -nodes -days 30 -subj "/CN=hil-test-ca" \
    -keyout ca-key.pem -out ca.pem >/dev/null 2>&1
issue() { # name cn extfile
    openssl req -newkey rsa:2048 -nodes -subj "/CN=$2" -keyout "$1-key.pem" \
        -out "$1.csr" >/dev/null 2>&1
    openssl x509 -req -in "$1.csr" -CA ca.pem -CAkey ca-key.pem -CAcreateserial \
        -days 30 -extfile "$3" -out "$1.pem" >/dev/null 2>&1
    rm -f "$1.csr"
}
printf 'subjectAltName=IP:127.0.0.1,DNS:localhost\nextendedKeyUsage=serverAuth,clientAuth\n' > router.ext
issue router router router.ext
printf 'extendedKeyUsage=clientAuth,serverAuth\nsubjectAltName=DNS:localhost\n' > client.ext
for cn in $clients; do
    issue "$cn" "$cn" client.ext
done
rm -f router.ext client.ext ca.srl
chmod 644 ./*.pem && chmod 600 ./*-key.pem
echo "certificates in $(pwd): ca.pem router.pem $(for cn in $clients; do printf '%s.pem ' "$cn"; done)"
