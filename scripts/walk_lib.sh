# Shared by the Xvfb walks (scripts/*_walk.sh): source it, then `walk_start ARGS…` opens the
# editor with ARGS under a fresh Xvfb at 1280 × 800 (settings in OUT/config, so no recovery
# offer or recent files from earlier runs move the panels), its frame log in OUT/frames.csv.
# Needs OUT, BIN and DISPLAY set; Xvfb, xdotool, x11-apps (xwd), imagemagick (convert).
mkdir -p "$OUT/config"
export XDG_CONFIG_HOME="$OUT/config"
EDITOR=""
XVFB=""
trap 'kill $EDITOR $XVFB 2>/dev/null || true' EXIT

walk_start() {
  Xvfb "$DISPLAY" -screen 0 1280x800x24 >"$OUT/xvfb.log" 2>&1 &
  XVFB=$!
  sleep 2
  AERODM_FRAME_LOG="$OUT/frames.csv" "$BIN" edit "$@" >"$OUT/editor.log" 2>&1 &
  EDITOR=$!
  win=""
  for _ in $(seq 60); do
    win=$(xdotool search --name aerodm 2>/dev/null | head -1 || true)
    [ -n "$win" ] && break
    sleep 1
  done
  [ -n "$win" ] || { echo "no editor window"; exit 1; }
  sleep "${WALK_SETTLE:-5}"
  xdotool windowsize "$win" 1280 800
  xdotool windowfocus "$win"
}

CONVERT=$(command -v /usr/bin/convert || command -v convert)
shot() { xwd -root -silent | "$CONVERT" xwd:- "$OUT/$1.png"; }
# Mouse and keys slowly enough for a few frames a second under software rendering.
click() { xdotool mousemove "$1" "$2"; sleep 0.4; xdotool mousedown 1; sleep 0.3; xdotool mouseup 1; sleep 1.5; }
key() { xdotool keydown "$1"; sleep 0.35; xdotool keyup "$1"; sleep 0.5; }
# Types into the drag value at (x, y): select its text, type, Enter.
typein() {
  click "$1" "$2"
  xdotool keydown ctrl; key a; xdotool keyup ctrl
  for k in $3; do key "$k"; done
  key Return
}
# Waits until planning is idle: the frame log's columns after the second (live planning, and
# in a show the other drones) all 0.
idle() {
  local start=$SECONDS
  sleep 5
  for _ in $(seq 160); do
    if tail -1 "$OUT/frames.csv" | awk -F, '{ for (i = 3; i <= NF; i++) if ($i != 0) exit 1 }'; then
      echo "idle after $((SECONDS - start)) s"
      return
    fi
    sleep 5
  done
}
