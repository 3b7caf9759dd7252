"""The checksum a G1 requires on every ``rt/lowcmd``: its motor board drops a command whose
``crc`` does not match.

The firmware computes it over the command's C struct (little-endian, naturally aligned: two mode
bytes and 2 bytes of padding, 35 motor commands of 28 bytes -- mode, 3 bytes of padding, q, dq,
tau, kp, kd as float32, a reserved uint32 -- then 4 reserved uint32), read as 250 uint32 words,
with CRC-32 polynomial 0x04C11DB7, initial value 0xFFFFFFFF, each word fed most significant bit
first, no reflection and no final XOR.  Fed so, it is the plain MSB-first CRC of each word's
big-endian bytes, which a byte table computes.
"""

from __future__ import annotations

import struct

from ulc_teleop.robots.unitree.idl import MOTOR_SLOTS, LowCmd_

POLYNOMIAL = 0x04C11DB7
_MOTOR_LAYOUT = "B3x5fI"
LOW_CMD_LAYOUT = "<2B2x" + _MOTOR_LAYOUT * MOTOR_SLOTS + "4I"  # the struct without its trailing crc word
LOW_CMD_WORDS = struct.calcsize(LOW_CMD_LAYOUT) // 4


def _table() -> tuple[int, ...]:
    table = []
    for byte in range(256):
        crc = byte << 24
        for _ in range(8):
            crc = ((crc << 1) ^ POLYNOMIAL if crc & 0x80000000 else crc << 1) & 0xFFFFFFFF
        table.append(crc)
    return tuple(table)


_TABLE = _table()


def crc32_words(words) -> int:
    """The firmware's CRC of a sequence of uint32 words."""
    crc = 0xFFFFFFFF
    for byte in struct.pack(f">{len(words)}I", *words):
        crc = ((crc << 8) & 0xFFFFFFFF) ^ _TABLE[(crc >> 24) ^ byte]
    return crc


def low_cmd_words(message: LowCmd_) -> tuple[int, ...]:
    """``message`` as the firmware's C struct sees it, crc excluded, as uint32 words."""
    fields = [message.mode_pr, message.mode_machine]
    for motor in message.motor_cmd:
        fields += [motor.mode, motor.q, motor.dq, motor.tau, motor.kp, motor.kd, motor.reserve]
    fields += list(message.reserve)
    return struct.unpack(f"<{LOW_CMD_WORDS}I", struct.pack(LOW_CMD_LAYOUT, *fields))


def low_cmd_crc(message: LowCmd_) -> int:
    return crc32_words(low_cmd_words(message))
