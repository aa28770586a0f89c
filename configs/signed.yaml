# Signed GCS and offboard links (MAVLink 2 signing): unsigned, wrongly signed, replayed or stale
# packets are refused (an unsigned HEARTBEAT is only noted for link liveness) and their senders get
# no answer; telemetry still flows to the configured ground-station and offboard addresses and to
# signed peers. The sim link is never signed.
#
# Create the key file first (either form works; keep it private):
#   python3 -c "import secrets; print(secrets.token_hex(32))" > attctl-signing.key   # 32 random bytes as 64 hex digits
#   printf '%s' 'my long passphrase' > attctl-signing.key                             # or a passphrase (SHA-256 hashed,
#   chmod 600 attctl-signing.key                                                      #  as MAVProxy's `signing setup`)
#
#   attctl sitl &
#   attctl run -c configs/signed.yaml
#   mavproxy.py --master udpin:127.0.0.1:14550 --cmd "signing setup my long passphrase"   # passphrase form
#
# The file holds 32 raw bytes, 64 hex digits or a passphrase (attctl.mavlink.codec.signing_key_from_file).
signing:
  key_file: attctl-signing.key   # relative to the working directory
  link_id: 1                     # our signing link id on the GCS link; the offboard link uses 2
