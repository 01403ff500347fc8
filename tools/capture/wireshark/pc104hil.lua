-- Wireshark dissector for pc104-hil captures (hil rig/master/tap --pcap).
-- Link type LINKTYPE_USER0 (147).  Each packet: a 4-byte pseudo-header
-- (version 1, port 1 = COM1 / 2 = COM2, direction 0 = PC104 to board /
-- 1 = board to PC104, kind) and then the frame's bytes exactly as on the wire.
-- Frames: ../../docs/protocol.md (board I on COM1, board II on COM2).
-- Install: copy to ~/.local/lib/wireshark/plugins/, or run
--   tshark -X lua_script:pc104hil.lua -r capture.pcapng

local p = Proto("pc104hil", "pc104-hil serial frame")

local kinds = {[0] = "frame", [1] = "frame, bad checksum", [2] = "partial frame",
               [3] = "stray bytes", [4] = "board II request"}
local f = {
  version = ProtoField.uint8("pc104hil.version", "Pseudo-header version"),
  port = ProtoField.uint8("pc104hil.port", "Port", base.DEC, {[1] = "COM1", [2] = "COM2"}),
  dir = ProtoField.uint8("pc104hil.dir", "Direction", base.DEC,
                         {[0] = "PC104 to board", [1] = "board to PC104"}),
  kind = ProtoField.uint8("pc104hil.kind", "Kind", base.DEC, kinds),
  msg = ProtoField.string("pc104hil.msg", "Message"),
  chk = ProtoField.uint8("pc104hil.chk", "CHK", base.HEX),
  chk_ok = ProtoField.bool("pc104hil.chk_ok", "Checksum good"),
  seq = ProtoField.uint8("pc104hil.seq", "SEQ", base.DEC, nil, 0xF0),
  zero = ProtoField.bool("pc104hil.zero", "ZERO", 8, nil, 0x08),
  brake = ProtoField.bool("pc104hil.brake", "BRAKE", 8, nil, 0x04),
  dir2 = ProtoField.bool("pc104hil.dir2", "DIR2", 8, nil, 0x02),
  dir1 = ProtoField.bool("pc104hil.dir1", "DIR1", 8, nil, 0x01),
  pwm1 = ProtoField.uint8("pc104hil.pwm1", "PWM1"),
  pwm2 = ProtoField.uint8("pc104hil.pwm2", "PWM2"),
  cerr = ProtoField.bool("pc104hil.cerr", "CERR", 8, nil, 0x02),
  wdt = ProtoField.bool("pc104hil.wdt", "WDT", 8, nil, 0x01),
  enc1 = ProtoField.uint16("pc104hil.enc1", "ENC1"),
  enc2 = ProtoField.uint16("pc104hil.enc2", "ENC2"),
  req = ProtoField.string("pc104hil.request", "Request"),
  hdg = ProtoField.uint16("pc104hil.hdg", "HDG (0.1 deg CW from north)"),
  x = ProtoField.int16("pc104hil.x", "X (counts)"),
  y = ProtoField.int16("pc104hil.y", "Y (counts)"),
  pos_lost = ProtoField.bool("pc104hil.pos_lost", "POS_LOST", 8, nil, 0x02),
  hdg_invalid = ProtoField.bool("pc104hil.hdg_invalid", "HDG_INVALID", 8, nil, 0x01),
  major = ProtoField.uint8("pc104hil.major", "Version major"),
  minor = ProtoField.uint8("pc104hil.minor", "Version minor"),
  nak = ProtoField.uint8("pc104hil.nak", "NAK of byte", base.HEX),
  raw = ProtoField.bytes("pc104hil.raw", "Bytes"),
}
p.fields = {}
for _, v in pairs(f) do table.insert(p.fields, v) end

local b2_names = {[0xC1] = "all", [0xC2] = "heading", [0xC3] = "position",
                  [0xC4] = "zeroed", [0xC5] = "version", [0xCF] = "NAK"}

local function checksum(t, fr)
  local sum = 0
  for i = 0, fr:len() - 1 do sum = (sum + fr(i, 1):uint()) % 256 end
  t:add(f.chk, fr(fr:len() - 1, 1))
  t:add(f.chk_ok, fr(fr:len() - 1, 1), sum == 0)
  return sum == 0
end

function p.dissector(buf, pinfo, tree)
  if buf:len() < 4 then return 0 end
  pinfo.cols.protocol = "PC104-HIL"
  local port, dir, kind = buf(1, 1):uint(), buf(2, 1):uint(), buf(3, 1):uint()
  local t = tree:add(p, buf(), "pc104-hil serial frame")
  t:add(f.version, buf(0, 1))
  t:add(f.port, buf(1, 1))
  t:add(f.dir, buf(2, 1))
  t:add(f.kind, buf(3, 1))
  local fr = buf(4)
  local n = fr:len()
  local name = (port == 1 and "COM1" or "COM2") .. (dir == 0 and " PC104>board " or
                                                   " board>PC104 ")
  local what = kinds[kind] or "?"
  if kind == 4 then
    what = "request '" .. string.char(fr(0, 1):uint()) .. "'"
    t:add(f.req, fr(0, 1), string.char(fr(0, 1):uint()))
  elseif kind == 0 or kind == 1 then
    local h = fr(0, 1):uint()
    if port == 1 and dir == 0 and n == 5 then
      what = "command"
      t:add(f.seq, fr(1, 1)); t:add(f.zero, fr(1, 1)); t:add(f.brake, fr(1, 1))
      t:add(f.dir2, fr(1, 1)); t:add(f.dir1, fr(1, 1))
      t:add(f.pwm1, fr(2, 1)); t:add(f.pwm2, fr(3, 1))
      what = what .. string.format(" seq=%d pwm1=%d pwm2=%d", bit.rshift(fr(1, 1):uint(), 4),
                                   fr(2, 1):uint(), fr(3, 1):uint())
    elseif port == 1 and dir == 1 and n == 7 then
      what = "reply"
      t:add(f.seq, fr(1, 1)); t:add(f.cerr, fr(1, 1)); t:add(f.wdt, fr(1, 1))
      t:add(f.enc1, fr(2, 2)); t:add(f.enc2, fr(4, 2))
      what = what .. string.format(" seq=%d enc1=%d enc2=%d", bit.rshift(fr(1, 1):uint(), 4),
                                   fr(2, 2):uint(), fr(4, 2):uint())
    elseif port == 2 and dir == 1 then
      what = b2_names[h] or "?"
      if h == 0xC1 then
        t:add(f.hdg, fr(1, 2)); t:add(f.x, fr(3, 2)); t:add(f.y, fr(5, 2))
        t:add(f.pos_lost, fr(7, 1)); t:add(f.hdg_invalid, fr(7, 1))
        what = what .. string.format(" hdg=%d x=%d y=%d", fr(1, 2):uint(), fr(3, 2):int(),
                                     fr(5, 2):int())
      elseif h == 0xC2 then
        t:add(f.hdg, fr(1, 2)); t:add(f.pos_lost, fr(3, 1)); t:add(f.hdg_invalid, fr(3, 1))
      elseif h == 0xC3 then
        t:add(f.x, fr(1, 2)); t:add(f.y, fr(3, 2))
        t:add(f.pos_lost, fr(5, 1)); t:add(f.hdg_invalid, fr(5, 1))
      elseif h == 0xC4 then
        t:add(f.pos_lost, fr(1, 1)); t:add(f.hdg_invalid, fr(1, 1))
      elseif h == 0xC5 then
        t:add(f.major, fr(1, 1)); t:add(f.minor, fr(2, 1))
      elseif h == 0xCF then
        t:add(f.nak, fr(1, 1))
      end
    end
    if not checksum(t, fr) then what = what .. " [BAD CHK]" end
  else
    t:add(f.raw, fr)
  end
  t:add(f.msg, what)
  pinfo.cols.info = name .. what
  return buf:len()
end

local encaps = wtap_encaps or wtap
DissectorTable.get("wtap_encap"):add(encaps.USER0, p)
