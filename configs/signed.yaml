# Signed GCS and offboard links (MAVLink 2 signing): unsigned, wrongly signed, replayed or stale
# packets are refused (an unsigned HEARTBEAT is only noted for link liveness) and their senders get
# no answer; telemetry still flows to the configured ground-station and offboard addresses and to
# signed peers. The sim link is never signed.
#
# Create the key file first, private to you: attctl refuses (exit 2) a key file that the group or
# others can read or write, as ssh refuses such a private key ("permissions 0644 are too open ... chmod 600").
# `umask 077` makes the new file 0600 from the start; either form works:
#   (umask 077; python3 -c "import secrets; print(secrets.token_hex(32))" > attctl-signing.key)  # 64 hex digits
#   (umask 077; printf '%s' 'my long passphrase' > attctl-signing.key)  # or a passphrase (SHA-256 hashed, as
#                                                                        #  MAVProxy's `signing setup` does)
#   chmod 600 attctl-signing.key   # a key file that already exists: make it private (a redirect keeps its mode)
#
#   attctl sitl &
#   attctl run -c configs/signed.yaml
#   mavproxy.py --master udpin:127.0.0.1:14550 --cmd "signing setup my long passphrase"   # passphrase form
#
# The file holds 32 raw bytes, 64 hex digits or a passphrase (attctl.mavlink.signing.signing_key_from_file);
# a symlink is followed and the file it leads to must be private.
signing:
  key_file: attctl-signing.key   # relative to the working directory
  link_id: 1                     # our signing link id on the GCS link; the offboard link uses 2
