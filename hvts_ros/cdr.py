"""Messages read from their CDR bytes without deserializing them (as a raw subscription delivers them):
a ValveState's head and samples for the observers that count or plot them (joint_states, the harness, the
recorder), any message of primitives, strings and headers (RawReader: the ECU, the plants' crank
subscription, the bench's observer) and a header with a sequence of such messages (RawArrayReader: the
plants' command arrays); and written as those bytes for a raw publish (RawWriter: the crank's clock and
crank states, the plants' events, state batches and rail batches; RawArrayWriter: the ECU's commands)."""
from __future__ import annotations

import array
import struct
import sys
from dataclasses import make_dataclass
from typing import NamedTuple

import numpy as np

from hvts_msgs.msg import ValveState

# the leading fields of ValveState that valve_state_head() walks on the wire
VALVE_STATE_HEAD = ('header', 'valve_id', 'first_sample', 'sample_period')
if tuple(ValveState.get_fields_and_field_types())[:len(VALVE_STATE_HEAD)] != VALVE_STATE_HEAD:
    raise ImportError(f'hvts_ros.cdr: ValveState no longer starts with {VALVE_STATE_HEAD}: mend '
                      'valve_state_head')
# CDR encapsulation id -> (byte order, alignment of 8-byte values): XCDR1 aligns them to 8, XCDR2 to 4
CDR_ENCAPSULATIONS = {0: ('>', 8), 1: ('<', 8), 6: ('>', 4), 7: ('<', 4)}


def valve_state_head(raw: bytes) -> tuple[str, int, str, int, int]:
    """(byte order, alignment of 8-byte values, valve_id, first_sample, offset of the first
    sample sequence's length) of a serialized ValveState (CDR as a raw subscription delivers
    it), read without deserializing it; ValueError for an encapsulation it does not know.
    Offsets count from the start of raw; CDR aligns them from the end of the 4-byte
    encapsulation header."""
    if len(raw) < 4 or raw[1] not in CDR_ENCAPSULATIONS:
        raise ValueError(f'ValveState: not a CDR encapsulation this reads (plain CDR or XCDR2): '
                         f'{bytes(raw[:2]).hex()}')
    order, a8 = CDR_ENCAPSULATIONS[raw[1]]
    u32 = struct.Struct(order + 'I').unpack_from
    pos = 4 + 8                             # header.stamp
    pos += 4 + u32(raw, pos)[0]             # header.frame_id: uint32 length, the bytes with their NUL
    pos += -(pos - 4) % 4
    n_vid = u32(raw, pos)[0]                # valve_id
    valve_id = bytes(raw[pos + 4:pos + 3 + n_vid]).decode()
    pos += 4 + n_vid
    pos += -(pos - 4) % a8
    first = struct.unpack_from(order + 'Q', raw, pos)[0]
    pos += 16                               # first_sample (uint64), sample_period (float64)
    return order, a8, valve_id, first, pos + -(pos - 4) % 4


def peek_valve_state(raw: bytes) -> tuple[str, int, int]:
    """(valve_id, first_sample, number of samples) of a serialized ValveState: what an observer
    that only counts samples needs (valve_state_head)."""
    order, _, valve_id, first, pos = valve_state_head(raw)
    return valve_id, first, struct.unpack_from(order + 'I', raw, pos)[0]


# messages read from their CDR bytes ---------------------------------------------------
class Stamp(NamedTuple):
    """builtin_interfaces/Time as a raw reader gives it (stamp_to_s reads it as it reads a Time)."""
    sec: int        # [s]
    nanosec: int    # [ns]


class Header(NamedTuple):
    """std_msgs/Header as a raw reader gives it."""
    stamp: Stamp
    frame_id: str


_CDR_PRIMITIVE = {'boolean': '?', 'octet': 'B', 'uint8': 'B', 'int8': 'b', 'char': 'B', 'int16': 'h',
                  'uint16': 'H', 'int32': 'i', 'uint32': 'I', 'int64': 'q', 'uint64': 'Q', 'float': 'f',
                  'double': 'd'}
_NATIVE_ORDER = '<' if sys.byteorder == 'little' else '>'


class RawReader:
    """A message of primitives, strings, std_msgs/Header and sequences of those, read from the CDR
    bytes a raw subscription delivers (raw=True) into a plain object with the message's field
    names (`header.stamp.sec` as in the message; a sequence of numbers as an array.array), without
    rclpy's deserialization: rclpy's typed take of such a message costs its subscriber about 20 us
    more than the raw take (docs/performance.md), at hundreds of messages a second per node.

        read = RawReader(ValveEvent)      # once
        e = read(raw)                     # e.valve_id, e.header.stamp, ...

    The layout comes from the message's own field list (a field added to a .msg is read without a
    change here); a field of another type is refused when the reader is made (TypeError), a
    buffer of an encapsulation it does not know or cut short when read (ValueError)."""

    def __init__(self, msg_type, name: str | None = None):
        self.fields = tuple(msg_type.get_fields_and_field_types().items())
        for k, v in self.fields:
            base = v.removeprefix('sequence<').removesuffix('>')
            if v != 'std_msgs/Header' and base not in _CDR_PRIMITIVE and base != 'string':
                raise TypeError(f'RawReader({msg_type.__name__}): field {k} of type {v} is not read from CDR here')
        self.cls = make_dataclass(name or f'Raw{msg_type.__name__}', [k for k, _ in self.fields], slots=True)
        self._plans: dict = {}

    def _plan(self, enc: int) -> list:
        """Steps over the buffer for one encapsulation: (0, alignment, Struct) a run of fixed-size
        values, (1, 0, None) a string, (2, 0, [last]) a sequence of strings (last: its bytes and
        strings as last read, or None), (3, element size,
        (typecode, swap)) a sequence of numbers, (4, 0, None) a header."""
        order, a8 = CDR_ENCAPSULATIONS[enc]
        steps: list = []
        run: list = []  # (typecode, size) of the current fixed run, its start aligned to run[0]'s
        for _, v in self.fields:
            code = _CDR_PRIMITIVE.get(v)
            if code is not None:
                size = min(struct.calcsize(code), a8)
                if run and size > min(struct.calcsize(run[0]), a8):  # its alignment is not the run's
                    steps.append(self._run(run, order, a8))
                    run = []
                run.append(code)
                continue
            if run:
                steps.append(self._run(run, order, a8))
                run = []
            if v == 'std_msgs/Header':
                steps.append((4, 0, None))
            elif v == 'string':
                steps.append((1, 0, None))
            elif v == 'sequence<string>':
                steps.append((2, 0, [None]))  # (its bytes and strings as last read: read_at)
            else:
                c = _CDR_PRIMITIVE[v.removeprefix('sequence<').removesuffix('>')]
                steps.append((3, min(struct.calcsize(c), a8), (c, order != _NATIVE_ORDER)))
        if run:
            steps.append(self._run(run, order, a8))
        return steps

    @staticmethod
    def _run(codes: list, order: str, a8: int) -> tuple:
        fmt, off = order, 0
        for c in codes:
            size = struct.calcsize(c)
            pad = -off % min(size, a8)
            fmt += 'x' * pad + c
            off += pad + size
        return (0, min(struct.calcsize(codes[0]), a8), struct.Struct(fmt))

    def __call__(self, raw):
        return self.read_at(raw, 4)[0]

    def read_at(self, raw, pos: int):
        """(the message, the offset just after it) for a message that begins at offset pos of raw,
        a whole serialized message whose encapsulation header gives the byte order: the message as
        an element of a sequence in another (RawArrayReader), each value aligned as it is in the
        whole stream."""
        try:
            plan = self._plans.get(raw[1])
            if plan is None:
                if len(raw) < 4 or raw[1] not in CDR_ENCAPSULATIONS:
                    raise ValueError(f'{self.cls.__name__}: not a CDR encapsulation this reads (plain CDR or '
                                     f'XCDR2): {bytes(raw[:2]).hex()}')
                plan = self._plans[raw[1]] = self._plan(raw[1])
            u32 = _U32[raw[1] & 1]
            vals = []
            for kind, a, s in plan:
                if kind == 0:
                    pos += -(pos - 4) % a
                    vals += s.unpack_from(raw, pos)
                    pos += s.size
                    continue
                pos += -(pos - 4) % 4
                if kind == 4:  # header: stamp (int32, uint32) and frame_id
                    sec, nsec, n = _HEAD[raw[1] & 1](raw, pos)
                    vals.append(Header(Stamp(sec, nsec), bytes(raw[pos + 12:pos + 11 + n]).decode()))
                    pos += 12 + n
                elif kind == 1:
                    n = u32(raw, pos)[0]
                    vals.append(bytes(raw[pos + 4:pos + 3 + n]).decode())
                    pos += 4 + n
                elif kind == 2:
                    # (a sequence of strings is most often the one before, a rail's valve ids: the
                    # same bytes from an aligned start read as the same strings)
                    last, start = s[0], pos
                    if last is not None and raw[pos:pos + len(last[0])] == last[0]:
                        vals.append(list(last[1]))
                        pos += len(last[0])
                        continue
                    count = u32(raw, pos)[0]
                    pos += 4
                    items = []
                    for _ in range(count):
                        pos += -(pos - 4) % 4
                        n = u32(raw, pos)[0]
                        items.append(bytes(raw[pos + 4:pos + 3 + n]).decode())
                        pos += 4 + n
                    if pos > len(raw):
                        raise ValueError('cut short')
                    s[0] = (bytes(raw[start:pos]), tuple(items))
                    vals.append(items)
                else:
                    count = u32(raw, pos)[0]
                    pos += 4
                    code, swap = s
                    arr = array.array(code)
                    if count:
                        pos += -(pos - 4) % a
                        end = pos + count * arr.itemsize
                        if end > len(raw):
                            raise ValueError('cut short')
                        arr.frombytes(raw[pos:end])
                        if swap:
                            arr.byteswap()
                        pos = end
                    vals.append(arr)
        except (struct.error, IndexError, ValueError) as exc:
            if isinstance(exc, ValueError) and str(exc).startswith(self.cls.__name__):
                raise
            raise ValueError(f'{self.cls.__name__}: a serialized message cut short or malformed ({exc})') from None
        return self.cls(*vals), pos


def _header_and_sequence(msg_type, what: str):
    """(the sequence field's name, its element class) of a message of a std_msgs/Header and one
    sequence of messages, else TypeError."""
    import importlib
    fields = tuple(msg_type.get_fields_and_field_types().items())
    kinds = [v for _, v in fields]
    if len(kinds) != 2 or kinds[0] != 'std_msgs/Header' or not kinds[1].startswith('sequence<') \
            or '/' not in kinds[1]:
        raise TypeError(f'{what}({msg_type.__name__}): not a header and one sequence of messages: {dict(fields)}')
    pkg, name = kinds[1].removeprefix('sequence<').removesuffix('>').split('/')
    return fields[1][0], getattr(importlib.import_module(f'{pkg}.msg'), name)


class RawArrayReader:
    """A message of a std_msgs/Header and one sequence of messages that RawReader reads
    (SolenoidCommandArray), read from the CDR bytes a raw subscription delivers into a plain
    object with the fields `header` and the sequence's (a list of the elements' RawReader
    objects), without rclpy's deserialization of every element.

        read = RawArrayReader(SolenoidCommandArray)      # once
        m = read(raw)                                    # m.header.stamp, m.commands[0].valve_id

    A buffer of an encapsulation it does not know, cut short or malformed, or with more than
    max_count elements (None: no bound), is refused (ValueError)."""

    def __init__(self, msg_type, max_count: int | None = None):
        name, element = _header_and_sequence(msg_type, 'RawArrayReader')
        self.element = RawReader(element)
        self.max_count = max_count
        self.cls = make_dataclass(f'Raw{msg_type.__name__}', ['header', name], slots=True)

    def __call__(self, raw):
        what = self.cls.__name__
        if len(raw) < 4 or raw[1] not in CDR_ENCAPSULATIONS:
            raise ValueError(f'{what}: not a CDR encapsulation this reads (plain CDR or XCDR2): {bytes(raw[:2]).hex()}')
        try:
            sec, nsec, n = _HEAD[raw[1] & 1](raw, 4)
            header = Header(Stamp(sec, nsec), bytes(raw[16:15 + n]).decode())
            pos = 16 + n
            pos += -(pos - 4) % 4
            count = _U32[raw[1] & 1](raw, pos)[0]
            pos += 4
            if count > len(raw) - pos:  # (every element takes a byte at least)
                raise ValueError(f'{count} elements in {len(raw) - pos} bytes')
            if self.max_count is not None and count > self.max_count:
                raise ValueError(f'{count} elements, more than the {self.max_count} allowed')
            items = []
            read = self.element.read_at
            for _ in range(count):
                m, pos = read(raw, pos)
                items.append(m)
        except (struct.error, IndexError, ValueError) as exc:
            raise ValueError(f'{what}: a serialized message cut short or malformed ({exc})') from None
        return self.cls(header, items)


_U32 = (struct.Struct('>I').unpack_from, struct.Struct('<I').unpack_from)  # by the encapsulation's low bit
_HEAD = (struct.Struct('>iII').unpack_from, struct.Struct('<iII').unpack_from)


class RawWriter:
    """The CDR bytes of a message of primitives, strings and std_msgs/Header from its field values,
    as rclpy serializes the message (plain CDR, little-endian): what a raw publish sends
    (Publisher.publish(bytes)), without building the message object and rclpy's conversion and
    serialization of it, which cost a SolenoidCommand's publisher about 5 us a message
    (docs/performance.md).

        write = RawWriter(SolenoidCommand)                                 # once
        pub.publish(write((sec, nanosec, ''), 'cyl1_intake1', 1, ...))     # the fields in order

    A header is given as (stamp sec [s], stamp nanosec [ns], frame_id), a builtin_interfaces/Time
    (rosgraph_msgs/Clock's clock) as (sec [s], nanosec [ns]), a float64[] as anything numpy
    reads as a row of floats (its bytes copied as they are: a state batch's columns), a
    string[] as a sequence of str. The layout comes from the message's own field list; a field
    of another type is refused when the writer is made (TypeError), a value out of its type's
    range when written (struct.error). One struct.Struct per set of string and sequence
    lengths, made at its first use."""

    def __init__(self, msg_type):
        self.fields = tuple(msg_type.get_fields_and_field_types().items())
        self._kinds = []  # per field: 'h' a header, 's' a string, 'D' a float64[], 'S' a string[], else its struct typecode
        for k, v in self.fields:
            if v == 'std_msgs/Header':
                self._kinds.append('h')
            elif v == 'builtin_interfaces/Time':
                self._kinds.append('t')
            elif v == 'string':
                self._kinds.append('s')
            elif v == 'sequence<double>':
                self._kinds.append('D')
            elif v == 'sequence<string>':
                self._kinds.append('S')
            elif v in _CDR_PRIMITIVE:
                self._kinds.append(_CDR_PRIMITIVE[v])
            else:
                raise TypeError(f'RawWriter({msg_type.__name__}): field {k} of type {v} is not written to CDR here')
        # the fields as steps (kind, first, end): each run of primitives one step 'p', whose values
        # go to the Struct as they are (a command's eight numbers, an event's twenty-odd)
        self._steps: list = []
        for i, kind in enumerate(self._kinds):
            if kind in _VARIABLE_KINDS or not self._steps or self._steps[-1][0] != 'p':
                self._steps.append(['p' if kind not in _VARIABLE_KINDS else kind, i, i + 1])
            else:
                self._steps[-1][2] = i + 1
        self._steps = [tuple(step) for step in self._steps]
        self._structs: dict = {}

    def __call__(self, *values) -> bytes:
        return self._pack(values, None)

    def body(self, values, start: int) -> bytes:
        """The fields' bytes (no encapsulation header) for a message that begins at offset start
        of a CDR stream (counted from the encapsulation's end): the message as an element of a
        sequence in another (RawArrayWriter), each value aligned as it is in the whole stream."""
        return self._pack(values, start % 8)

    def _pack(self, values, start: int | None) -> bytes:
        args, lengths = [_CDR_LE] if start is None else [], []
        if len(values) != len(self._kinds):
            raise ValueError(f'{len(values)} values for the {len(self._kinds)} fields of the message')
        for kind, i, end in self._steps:
            if kind == 'p':
                args += values[i:end]
                continue
            v = values[i]
            if kind == 'h':
                sec, nanosec, frame = v
                b = frame.encode()
                args += (sec, nanosec, len(b) + 1, b)
                lengths.append(len(b))
            elif kind == 't':
                args += v
            elif kind == 's':
                b = v.encode()
                args += (len(b) + 1, b)
                lengths.append(len(b))
            elif kind == 'D':
                b = np.ascontiguousarray(v, dtype='<f8').tobytes()
                args += (len(b) // 8, b) if b else (0,)
                lengths.append(len(b) // 8)
            elif kind == 'S':
                bs = [x.encode() for x in v]
                args.append(len(bs))
                for b in bs:
                    args += (len(b) + 1, b)
                lengths.append(tuple(len(b) for b in bs))
        key = (tuple(lengths), start)
        s = self._structs.get(key)
        if s is None:
            if len(self._structs) >= 256:  # (lengths seen once, e.g. a last batch cut short: not kept for ever)
                self._structs.clear()
            s = self._structs[key] = self._struct(*key)
        return s.pack(*args)

    def _struct(self, lengths: tuple, start: int | None) -> struct.Struct:
        """The Struct of the message for these string lengths (their NUL included by 's'
        padding): each value aligned to its size (8 at most), counted from the encapsulation's
        end; start None: the whole message, with its encapsulation header, else its fields alone
        beginning at offset start."""
        fmt, off, n = ['<4s'] if start is None else ['<'], start or 0, iter(lengths)

        def put(code: str, size: int, align: int):
            nonlocal off
            pad = -off % align
            fmt.append('x' * pad + code)
            off += pad + size

        for kind in self._kinds:
            if kind == 't':
                put('iI', 8, 4)
            elif kind in ('h', 's'):
                if kind == 'h':
                    put('iI', 8, 4)
                length = next(n)
                put('I', 4, 4)
                put(f'{length + 1}s', length + 1, 1)
            elif kind == 'D':  # the count, then the values from an 8-aligned offset (if any: as Fast CDR)
                count = next(n)
                put('I', 4, 4)
                if count:
                    put(f'{8 * count}s', 8 * count, 8)
            elif kind == 'S':
                lengths_s = next(n)
                put('I', 4, 4)
                for length in lengths_s:
                    put('I', 4, 4)
                    put(f'{length + 1}s', length + 1, 1)
            else:
                size = struct.calcsize(kind)
                put(kind, size, min(size, 8))
        return struct.Struct(''.join(fmt))


class RawArrayWriter:
    """The CDR bytes of a message of a std_msgs/Header and one sequence of messages that
    RawWriter writes (SolenoidCommandArray: the header and its commands), as rclpy serializes it
    (plain CDR, little-endian), for a raw publish.

        write = RawArrayWriter(SolenoidCommandArray)                      # once
        pub.publish(write((sec, nanosec, ''), [(header, 'cyl1_intake1', 1, ...), ...]))

    Each element is given as RawWriter's values of the element type, in field order."""

    def __init__(self, msg_type):
        self.element = RawWriter(_header_and_sequence(msg_type, 'RawArrayWriter')[1])

    def __call__(self, header, elements) -> bytes:
        sec, nanosec, frame = header
        b = frame.encode()
        off = 8 + 4 + len(b) + 1                          # stamp, frame_id's length and bytes with the NUL
        pad = -off % 4
        parts = [_HEAD_LE(_CDR_LE, sec, nanosec, len(b) + 1), b, b'\0' * (1 + pad), _U32_LE(len(elements))]
        off += pad + 4
        body = self.element.body
        for values in elements:
            part = body(values, off)
            parts.append(part)
            off += len(part)
        return b''.join(parts)


_VARIABLE_KINDS = frozenset('htsDS')  # RawWriter's kinds of field that are not one primitive value
_HEAD_LE = struct.Struct('<4siII').pack
_U32_LE = struct.Struct('<I').pack
_CDR_LE = b'\x00\x01\x00\x00'  # the encapsulation header of plain CDR, little-endian
