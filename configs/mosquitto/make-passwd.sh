#!/usr/bin/env bash
# Create the broker's password file: one random password per user, each also written to
# OUTDIR/<user>.password (mode 600) for that rover's or operator's [mqtt] password_file.
#   configs/mosquitto/make-passwd.sh OUTDIR operator rover1 rover2 rover3
# The plain passwords never appear on a command line: they are written to the file, which
# mosquitto_passwd -U then hashes in place.
set -euo pipefail
out="$1"; shift
mkdir -p "$out"
umask 077
passwd="$out/rover-iba.passwd"
: > "$passwd"
for user in "$@"; do
  case "$user" in *:*|"") echo "bad user name: '$user'" >&2; exit 2;; esac
  pw="$(head -c 18 /dev/urandom | base64 | tr -d '/+=')"
  printf '%s\n' "$pw" > "$out/$user.password"
  printf '%s:%s\n' "$user" "$pw" >> "$passwd"
done
mosquitto_passwd -U "$passwd"
echo "wrote $passwd and $# password file(s)"
