"""Recording console runs to MCAP files (docs/recording.md), reading them back, replay."""

from server.recording.channels import CHANNELS, ChannelSpec
from server.recording.reader import Message, messages, repair, summary
from server.recording.recorder import ConsoleRecording
from server.recording.writer import McapWriter, WriterStats

__all__ = [
    "CHANNELS",
    "ChannelSpec",
    "ConsoleRecording",
    "McapWriter",
    "Message",
    "WriterStats",
    "messages",
    "repair",
    "summary",
]
