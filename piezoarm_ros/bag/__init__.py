"""rosbag2-compatible MCAP bags: writing, reading, checking and recovery after a crash.

A bag is a directory ``NAME/`` holding ``metadata.yaml`` and ``NAME_0.mcap``,
laid out as rosbag2 (ROS 2 Jazzy) writes it with its MCAP storage plugin, so
``ros2 bag info``/``ros2 bag play``, Foxglove and ``rosbags`` open it:

* MCAP profile ``ros2``; one schema per message type, encoding ``ros2msg``,
  holding the full message definition (the type, then every dependency after
  a line of 80 ``=`` and ``MSG: pkg/Type``), built from the ``.msg`` files
  of the ROS install (:mod:`.schemas`); messages are raw ``cdr`` bytes as
  they came from DDS.
* Channel metadata ``offered_qos_profiles`` (a YAML string) and
  ``topic_type_hash`` (the RIHS01 type hash), as ``rosbag2_storage_mcap`` does.
* A ``rosbag2`` MCAP metadata record holding ``serialized_metadata``, and the
  same information in ``metadata.yaml`` (rosbag2 metadata version 9, where
  ``offered_qos_profiles`` is a YAML sequence, not a string), including
  rosbag2's ``custom_data``.

Times are integer nanoseconds everywhere. :class:`BagWriter` pushes what it
has to the operating system every ``flush_period_s`` seconds, so a recorder
killed with SIGKILL leaves an MCAP file without a summary from which
:func:`recover` rebuilds a complete bag; while it writes, it holds the
bag's lock, which :func:`recover` respects. :class:`BagReader` reads
complete and truncated bags. Nothing here imports rclpy or the model core.

Modules: :mod:`.records` (the data types), :mod:`.metadata` (metadata.yaml,
the YAML dumper, safe reading), :mod:`.schemas` (message definitions),
:mod:`.lock`, :mod:`.files` (finding and scanning MCAP files),
:mod:`.mcapfile` (writing one MCAP file), :mod:`.writer`, :mod:`.reader`,
:mod:`.recovery` (:func:`recover` and :func:`~.recovery.copy_bag`), :mod:`.check`.
"""

from .reader import BagReader
from .records import DEFAULT_CHUNK_SIZE, BagMessage, QosProfile, TopicInfo
from .recovery import recover
from .writer import BagWriter

__all__ = [
    "DEFAULT_CHUNK_SIZE",
    "BagMessage",
    "BagReader",
    "BagWriter",
    "QosProfile",
    "TopicInfo",
    "recover",
]
