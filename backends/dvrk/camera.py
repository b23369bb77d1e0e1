"""Stereo cameras of the dVRK backend: two ROS image topics, or two local OpenCV devices.

ROS: left and right sensor_msgs/Image are paired by header stamp (within ``sync_tolerance_s``);
:meth:`RosStereoCamera.get_stereo` returns the newest pair whose two images arrived after the call
and are stamped later than the newest image of their view then, so the picture is taken after the
arm stopped. Stamps are only compared with stamps of the same camera: its clock may lag this
computer's or stay at 0 (then arrival order alone decides; a frame already in transit at the call
counts). OpenCV: both devices are grabbed, then decoded
(``grab`` both first keeps the two exposures close), and stamped with the backend clock.
Frame timeouts are wall time (they watch a link). Images are H x W x 3 uint8 BGR.
"""

from __future__ import annotations

from spm.backend import NoFrame, StereoFrame


def _check_size(name: str, config, left, right) -> None:
    want = tuple(config.image_size_px)
    for side, img in (("left", left), ("right", right)):
        got = (img.shape[1], img.shape[0])
        if got != want:
            raise NoFrame(f"camera {name}: the {side} image is {got[0]}x{got[1]}, setup.cameras.{name}.image_size_px says {want[0]}x{want[1]}")


class RosStereoCamera:
    def __init__(self, name: str, link, config, options, clock):
        self.name = name
        self.link = link
        self.config = config
        self.options = options
        self.clock = clock
        self.topics = options.topics(name)

    def get_stereo(self, timeout_s: float) -> StereoFrame:
        feed = self.link.feed
        pair = feed.wait_pair(feed.mark(), timeout_s)
        if pair is None:
            why = f"; last problem: {feed.errors[-1]}" if feed.errors else ""
            seen = f"{len(feed.left)} left and {len(feed.right)} right images buffered"
            raise NoFrame(f"camera {self.name}: no synchronised pair on {self.topics['left']} and {self.topics['right']} within {timeout_s:g} s ({seen}){why}")
        left, right = pair
        _check_size(self.name, self.config, left.pixels, right.pixels)
        meta = {"source": "ros", "left_topic": self.topics["left"], "right_topic": self.topics["right"], "stamp_skew_s": abs(left.stamp_s - right.stamp_s)}
        return StereoFrame(left.pixels.copy(), right.pixels.copy(), self.clock.relative(left.stamp_s), self.name, meta)

    def info(self, timeout_s: float) -> tuple[dict, dict] | None:
        """The two CameraInfo dicts, waiting up to ``timeout_s`` (wall) for them."""
        feed = self.link.feed
        import time

        deadline = time.monotonic() + timeout_s
        with feed.cond:
            while not ("left" in feed.info and "right" in feed.info):
                left = deadline - time.monotonic()
                if left <= 0:
                    return None
                feed.cond.wait(min(left, 0.05))
            return feed.info["left"], feed.info["right"]


class OpenCvStereoCamera:
    def __init__(self, name: str, config, options, clock):
        self.name = name
        self.config = config
        self.options = options
        self.clock = clock
        self.caps: list = []
        """The cv2.VideoCapture of each device, once :meth:`open`."""

    def open(self) -> None:
        """Open both devices; if either cannot be opened, release the one that was and raise."""
        import cv2

        from spm.backend import BackendError

        try:
            for side, device in (("left", self.options.left_device), ("right", self.options.right_device)):
                if device is None:
                    raise BackendError(f"setup.backends.dvrk.cameras.{self.name}.{side}_device: needed with source: opencv")
                cap = cv2.VideoCapture(device)
                if not cap.isOpened():
                    cap.release()
                    raise BackendError(f"camera {self.name}: OpenCV cannot open the {side} device {device!r}")
                self.caps.append(cap)
        except BaseException:
            self.close()
            raise

    def get_stereo(self, timeout_s: float) -> StereoFrame:
        if len(self.caps) != 2:
            raise NoFrame(f"camera {self.name}: devices not open")
        if not all(cap.grab() for cap in self.caps):
            raise NoFrame(f"camera {self.name}: a device returned no frame ({self.options.left_device!r}, {self.options.right_device!r})")
        stamp = self.clock.now()
        frames = [cap.retrieve() for cap in self.caps]
        if not all(ok for ok, _ in frames):
            raise NoFrame(f"camera {self.name}: a device's frame could not be decoded")
        left, right = (img for _, img in frames)
        _check_size(self.name, self.config, left, right)
        return StereoFrame(left, right, stamp, self.name, {"source": "opencv"})

    def close(self) -> None:
        for cap in self.caps:
            cap.release()
        self.caps = []
