"""The data link layer (DS 301 §4): the MN's and the CN's cycle engines, their error counters
and the cycle timer. They move frames and count; NMT decides (epl.nmt), the device binds the
object dictionary to them (epl.device)."""
