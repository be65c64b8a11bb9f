#!/usr/bin/env bash
# Create the broker's password file: one random password per user, each also written to
# OUTDIR/<user>.password (mode 600) for that rover's or operator's [mqtt] password_file.
#   configs/mosquitto/make-passwd.sh OUTDIR operator rover1 rover2 rover3
set -euo pipefail
out="$1"; shift
mkdir -p "$out"
umask 077
: > "$out/rover-iba.passwd"
for user in "$@"; do
  pw="$(head -c 18 /dev/urandom | base64 | tr -d '/+=')"
  printf '%s\n' "$pw" > "$out/$user.password"
  mosquitto_passwd -b "$out/rover-iba.passwd" "$user" "$pw"
done
echo "wrote $out/rover-iba.passwd and $# password file(s)"
