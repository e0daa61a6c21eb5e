"""``rwarp view``: the desktop viewer, a GLFW window that warps the newest frame every frame.

The window's OpenGL context (4.3 core, through GLFW) runs the same ``WarpPipeline`` as the
headless client; the warp's colour buffer is drawn straight into the window
(``shaders/present.glsl``, no readback), with a text overlay rendered by Pillow into a
texture. Controls (also in ``docs/view.md``): drag with the left mouse button to look,
W/A/S/D to move, Q/E down/up, Shift faster; 1/2/3 warp method stale/diffuse/full; +/- search
steps; N cycles the server's normal smoothing (S is taken by WASD); H hides the overlay;
R returns to the start camera; Esc quits.
"""

from __future__ import annotations

import statistics
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import moderngl
import numpy as np
from numpy.typing import NDArray

from rwarp.client.camera_path import FlyCamera, Keyframe, RecordedPath, save_path
from rwarp.client.display import ClientOptions, DisplayFrame, DisplayLoop
from rwarp.client.headless import gave_up_reason, print_notice, wait_for_first_frame
from rwarp.client.warp import METHODS, WarpSettings
from rwarp.common.camera import Camera
from rwarp.common.cli import UserError
from rwarp.common.extras import MissingExtraError, require
from rwarp.common.gl import GLError, shader_source
from rwarp.common.layers import SMOOTHING_MODES
from rwarp.common.protocol import SessionSettings

SHADER_DIR = Path(__file__).parent / "shaders"
WARP_COLOR_BINDING = 0  # the warp's colour buffer, read by present.glsl
LOOK_DEG_PER_PX = 0.15
MOVE_UNITS_PER_S = 2.0
FAST_FACTOR = 4.0
STEP_CHANGE = 5
STATS_READ_S = 0.25  # how often the warp is read back for the failed-pixel share
OVERLAY_REFRESH_S = 0.25
OVERLAY_MARGIN_PX = 8
OVERLAY_FONT_PX = 14
CLEAR_COLOR = (0.08, 0.08, 0.1)
WAITING_SLEEP_S = 0.01


def overlay_lines(
    frame: DisplayFrame, options: ClientOptions, settings: WarpSettings, asked_smoothing: str
) -> list[str]:
    """The overlay's text for one display frame."""

    def ms(value: float | None, digits: int = 0) -> str:
        return "-" if value is None else f"{value:.{digits}f}"

    stats = frame.receiver
    failed = frame.warp_stats.get("failed_share")
    shown_smoothing = frame.shown.header.smooth_normals if frame.shown is not None else "-"
    chosen = "-"  # what the server chose for the link, and its estimate of it
    if frame.shown is not None:
        header = frame.shown.header
        size = f"{header.payload.width}x{header.payload.height}"
        chosen = f"{header.payload.codec} q{header.quality} {size}"
        chosen += "" if header.link_mbps is None else f"  link ~{header.link_mbps:.1f} Mbit/s"
    waiting = "" if frame.shown is not None else "  (waiting for the first frame)"
    return [
        f"{stats.state.upper()}  {options.server}  scene {options.session.scene}{waiting}",
        f"display {frame.display_fps:5.1f} fps   frame age {ms(frame.age_ms)} ms   "
        f"RTT {ms(stats.rtt_ms, 1)} ms",
        f"received {stats.frames_per_s:4.1f} fps   {stats.mbit_per_s:6.1f} Mbit/s   "
        f"decode {ms(stats.decode_ms)} ms",
        f"frames {chosen}",
        f"warp {settings.method}  steps {settings.steps}  failed "
        + ("-" if failed is None else f"{100.0 * failed:.1f} %")
        + f"  smoothing {shown_smoothing} (asked {asked_smoothing})",
        "drag: look  WASDQE: move  1/2/3: method  +/-: steps  N: smoothing  H R Esc",
    ]


def render_text(lines: list[str]) -> NDArray[np.uint8]:
    """White text on a translucent dark box, RGBA, row 0 at the top."""
    from PIL import Image, ImageDraw, ImageFont

    font = ImageFont.load_default(size=OVERLAY_FONT_PX)
    text = "\n".join(lines)
    probe = ImageDraw.Draw(Image.new("RGBA", (1, 1)))
    box = [round(v) for v in probe.multiline_textbbox((0, 0), text, font=font, spacing=3)]
    left, top, right, bottom = box
    pad = 6
    image = Image.new("RGBA", (right - left + 2 * pad, bottom - top + 2 * pad), (0, 0, 0, 150))
    ImageDraw.Draw(image).multiline_text(
        (pad - left, pad - top), text, font=font, fill=(255, 255, 255, 255), spacing=3
    )
    return np.asarray(image)


class Presenter:
    """Draws the warped frame and the overlay into the window's framebuffer."""

    def __init__(self, ctx: moderngl.Context) -> None:
        self.ctx = ctx
        self._warp = self._program("DRAW_WARP")
        self._overlay = self._program("DRAW_OVERLAY")
        self._warp_vao = ctx.vertex_array(self._warp, [])
        self._overlay_vao = ctx.vertex_array(self._overlay, [])
        self._texture: moderngl.Texture | None = None

    def _program(self, kind: str) -> moderngl.Program:
        try:
            return self.ctx.program(
                vertex_shader=shader_source(SHADER_DIR, "present", {"VERTEX_SHADER": 1}),
                fragment_shader=shader_source(
                    SHADER_DIR,
                    "present",
                    {"FRAGMENT_SHADER": 1, kind: 1, "WARP_COLOR_BINDING": WARP_COLOR_BINDING},
                ),
            )
        except moderngl.Error as error:
            raise GLError(f"{SHADER_DIR / 'present.glsl'} ({kind}): {error}") from error

    def draw_warp(self, color: moderngl.Buffer, width: int, height: int) -> None:
        color.bind_to_storage_buffer(WARP_COLOR_BINDING)
        self._warp["image_size"] = (width, height)
        self._warp["rect"] = (-1.0, -1.0, 1.0, 1.0)
        self._warp_vao.render(moderngl.TRIANGLE_STRIP, vertices=4)

    def set_overlay(self, rgba: NDArray[np.uint8]) -> None:
        size = (rgba.shape[1], rgba.shape[0])
        if self._texture is None or self._texture.size != size:
            if self._texture is not None:
                self._texture.release()
            self._texture = self.ctx.texture(size, 4)
        self._texture.write(np.ascontiguousarray(rgba).tobytes())

    def draw_overlay(self, framebuffer: tuple[int, int]) -> None:
        if self._texture is None:
            return
        (width, height), (tex_w, tex_h) = framebuffer, self._texture.size
        left = -1.0 + 2.0 * OVERLAY_MARGIN_PX / width
        top = 1.0 - 2.0 * OVERLAY_MARGIN_PX / height
        self._overlay["rect"] = (left, top - 2.0 * tex_h / height, left + 2.0 * tex_w / width, top)
        self._texture.use(0)
        self._overlay["overlay"] = 0
        self.ctx.enable(moderngl.BLEND)
        self.ctx.blend_func = moderngl.SRC_ALPHA, moderngl.ONE_MINUS_SRC_ALPHA
        self._overlay_vao.render(moderngl.TRIANGLE_STRIP, vertices=4)
        self.ctx.disable(moderngl.BLEND)


@dataclass
class ViewerRun:
    """What ``run_viewer`` asks for beyond the session: when to stop and what to save."""

    frames: int | None = None  # stop after this many frames from the first received one
    screenshot: Path | None = None
    record: Path | None = None
    first_frame_timeout_s: float = 60.0
    vsync: bool = True


class Controls:
    """Keyboard and mouse state of the window, applied to the fly camera once per frame."""

    def __init__(self, window: Any, start: Camera) -> None:
        import glfw

        self.glfw, self.window, self.start = glfw, window, start
        self.fly = FlyCamera.from_camera(start)
        self.pressed: list[int] = []
        self.overlay = True
        self._cursor: tuple[float, float] | None = None
        glfw.set_key_callback(window, self._on_key)

    def _on_key(self, window: Any, key: int, scancode: int, action: int, mods: int) -> None:
        if action == self.glfw.PRESS:
            self.pressed.append(key)

    def update(self, dt_s: float) -> Camera:
        glfw, window = self.glfw, self.window
        if glfw.get_mouse_button(window, glfw.MOUSE_BUTTON_LEFT) == glfw.PRESS:
            x, y = glfw.get_cursor_pos(window)
            if self._cursor is not None:
                dx, dy = x - self._cursor[0], y - self._cursor[1]
                self.fly.look(dx * LOOK_DEG_PER_PX, -dy * LOOK_DEG_PER_PX)
            self._cursor = (x, y)
        else:
            self._cursor = None

        def held(*keys: int) -> float:
            return float(any(glfw.get_key(window, key) == glfw.PRESS for key in keys))

        speed = MOVE_UNITS_PER_S * dt_s * (1.0 + (FAST_FACTOR - 1.0) * held(glfw.KEY_LEFT_SHIFT))
        self.fly.move(
            forward=speed * (held(glfw.KEY_W) - held(glfw.KEY_S)),
            right=speed * (held(glfw.KEY_D) - held(glfw.KEY_A)),
            up=speed * (held(glfw.KEY_E) - held(glfw.KEY_Q)),
        )
        return self.fly.camera()

    def handle_keys(self, loop: DisplayLoop, ask_smoothing: Any) -> None:
        """Apply the discrete keys pressed since the last frame."""
        glfw = self.glfw
        keys, self.pressed = self.pressed, []
        for key in keys:
            if key in (glfw.KEY_1, glfw.KEY_2, glfw.KEY_3):
                loop.retune(method=METHODS[key - glfw.KEY_1])
            elif key in (glfw.KEY_EQUAL, glfw.KEY_KP_ADD):
                loop.retune(steps=min(loop.settings.steps + STEP_CHANGE, 1000))
            elif key in (glfw.KEY_MINUS, glfw.KEY_KP_SUBTRACT):
                loop.retune(steps=max(loop.settings.steps - STEP_CHANGE, 0))
            elif key == glfw.KEY_N:
                ask_smoothing()
            elif key == glfw.KEY_H:
                self.overlay = not self.overlay
            elif key == glfw.KEY_R:
                self.fly = FlyCamera.from_camera(self.start)
            elif key == glfw.KEY_ESCAPE:
                glfw.set_window_should_close(self.window, True)


def open_window(width: int, height: int, vsync: bool) -> Any:
    """A GLFW window with a current OpenGL 4.3 core context; ``UserError`` if none opens."""
    import glfw

    glfw.ERROR_REPORTING = "raise"
    try:
        if not glfw.init():
            raise UserError("GLFW could not start (no display? try --headless)")
        glfw.window_hint(glfw.CONTEXT_VERSION_MAJOR, 4)
        glfw.window_hint(glfw.CONTEXT_VERSION_MINOR, 3)
        glfw.window_hint(glfw.OPENGL_PROFILE, glfw.OPENGL_CORE_PROFILE)
        glfw.window_hint(glfw.OPENGL_FORWARD_COMPAT, True)
        window = glfw.create_window(width, height, "rwarp view", None, None)
    except glfw.GLFWError as error:
        glfw.terminate()
        raise UserError(
            f"no window ({error}); on a machine without a display use --headless"
        ) from None
    glfw.make_context_current(window)
    glfw.swap_interval(1 if vsync else 0)
    return window


def run_viewer(options: ClientOptions, run: ViewerRun) -> int:
    try:
        require("viewer", "the viewer's window (or use --headless)")
    except MissingExtraError as error:
        raise UserError(str(error)) from None
    import glfw

    from rwarp.client.warp import WarpPipeline

    window = open_window(options.session.width, options.session.height, run.vsync)
    ctx = moderngl.create_context(require=430)
    pipeline = WarpPipeline(ctx)
    presenter = Presenter(ctx)
    receiver = options.receiver(notify=print_notice)
    loop = options.display_loop(pipeline, receiver)
    controls = Controls(window, options.start)
    smoothing = [options.session.smooth_normals]

    def ask_smoothing() -> None:
        index = SMOOTHING_MODES.index(smoothing[0])
        smoothing[0] = SMOOTHING_MODES[(index + 1) % len(SMOOTHING_MODES)]
        receiver.send_settings(SessionSettings(smooth_normals=smoothing[0]))

    keyframes: list[Keyframe] = []
    ages: list[float] = []
    counted = 0
    start = last = time.perf_counter()
    next_read = next_overlay = 0.0
    receiver.start()
    try:
        while not glfw.window_should_close(window):
            glfw.poll_events()
            now = time.perf_counter()
            camera = controls.update(now - last)
            last = now
            controls.handle_keys(loop, ask_smoothing)
            read = now >= next_read
            frame = loop.step(camera, read=read)
            if read:
                next_read = now + STATS_READ_S
            gave_up = gave_up_reason(frame.receiver, options.server)
            if gave_up is not None:
                raise UserError(gave_up)  # refused or unreachable: nothing more will come
            waiting = frame.shown is None and run.frames is not None
            if waiting and now - start > run.first_frame_timeout_s:
                wait_for_first_frame(receiver, 0.0)  # raises, naming the state
            size = glfw.get_framebuffer_size(window)
            ctx.screen.use()
            ctx.viewport = (0, 0, *size)
            ctx.clear(*CLEAR_COLOR)
            if frame.shown is not None:
                presenter.draw_warp(
                    pipeline.color_buffer(), options.session.width, options.session.height
                )
                counted += 1
                if frame.age_ms is not None:
                    ages.append(frame.age_ms)
            if now >= next_overlay:
                lines = overlay_lines(frame, options, loop.settings, smoothing[0])
                presenter.set_overlay(render_text(lines))
                next_overlay = now + OVERLAY_REFRESH_S
            if controls.overlay:
                presenter.draw_overlay(size)
            if not keyframes or now - start > keyframes[-1].time_s:
                keyframes.append(Keyframe(now - start, camera))
            if run.frames is not None and counted >= run.frames:
                if run.screenshot is not None:
                    save_screenshot(ctx, size, run.screenshot)
                break
            glfw.swap_buffers(window)
            if frame.shown is None:
                time.sleep(WAITING_SLEEP_S)  # nothing to warp yet: no need to spin
        wall_s = time.perf_counter() - start
    finally:
        receiver.stop()
        pipeline.release()
        glfw.terminate()
    if run.record is not None:
        save_path(run.record, RecordedPath(tuple(keyframes)))
    stats = receiver.stats()
    age = f"{statistics.median(ages):.0f} ms" if ages else "-"
    rtt = "-" if stats.rtt_ms is None else f"{stats.rtt_ms:.1f} ms"
    frames = loop.frames
    print(
        f"view: {frames} frames in {wall_s:.1f} s ({frames / wall_s:.1f} fps), "
        f"median frame age {age}, RTT {rtt}, {stats.frames_decoded} frames received",
        file=sys.stderr,
    )
    return 0


def save_screenshot(ctx: moderngl.Context, size: tuple[int, int], path: Path) -> None:
    """The window's back buffer as drawn this frame (overlay included) to a PNG."""
    from PIL import Image

    data = ctx.screen.read(viewport=(0, 0, *size), components=3)
    image = np.frombuffer(data, np.uint8).reshape(size[1], size[0], 3)[::-1]
    path.parent.mkdir(parents=True, exist_ok=True)
    Image.fromarray(image).save(path)
