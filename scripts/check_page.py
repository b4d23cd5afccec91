#!/usr/bin/env python3
"""Checks a self-contained HTML page in a real browser: Debian's chromium, headless, driven over
the DevTools protocol on a pipe (stdlib only; scripts/recordings-check.sh runs it on report.html).

For each viewport (default a phone, 390x844, and a desk screen, 1280x900): load the page, wait for
its load event and a quiet half second, evaluate every --check expression (it must return "ok",
else what it returns is the failure), take a screenshot (NAME.png in OUTDIR). Every request other
than the page's own file:// URL is recorded and blocked (file:// neighbours, http(s), websockets,
beacons alike). Also written: dom.html, text.txt (innerText, which --expect texts must be in),
requests.txt. Exit 1 on any request, missing text or failed check; 2 when the browser fails.

usage: check_page.py PAGE.html OUTDIR [--expect TEXT]... [--check JS]... [--size NAME=WxH]...
"""
import json, os, queue, subprocess, sys, tempfile, threading, time, shutil, base64
from urllib.parse import urldefrag
from pathlib import Path

ALLOWED_SCHEMES = ("data:", "blob:", "about:", "javascript:", "chrome-error:")


def main(argv):
    args, expects, sizes, checks = [], [], [], []
    it = iter(argv)
    for a in it:
        if a == "--expect":
            expects.append(next(it))
        elif a == "--check":
            checks.append(next(it))
        elif a == "--size":
            sizes.append(next(it))
        else:
            args.append(a)
    if len(args) != 2:
        sys.exit(__doc__)
    page, outdir = Path(args[0]).resolve(), Path(args[1])
    outdir.mkdir(parents=True, exist_ok=True)
    sizes = sizes or ["phone=390x844", "desk=1280x900"]
    page_url = page.as_uri()
    chromium = os.environ.get("CHROMIUM", "/usr/bin/chromium")
    timeout = float(os.environ.get("CHECK_TIMEOUT", "30"))   # per step, seconds
    settle = float(os.environ.get("CHECK_SETTLE", "0.5"))    # quiet time after load
    profile = tempfile.mkdtemp(prefix="chk-profile-")

    to_r, to_w = os.pipe()      # we write -> chromium fd 3
    from_r, from_w = os.pipe()  # chromium fd 4 -> we read

    def child_fds():  # dup first: the pipe fds may themselves be 3/4 (and CLOEXEC)
        a, b = os.dup(to_r), os.dup(from_w)
        os.dup2(a, 3); os.dup2(b, 4)

    cmd = [chromium, "--headless", "--no-sandbox", "--disable-gpu",
           "--remote-debugging-pipe", "--user-data-dir=" + profile,
           "--no-first-run", "--no-default-browser-check",
           "--disable-background-networking", "--disable-component-update",
           "--disable-sync", "--disable-extensions", "--disable-dev-shm-usage",
           "--no-proxy-server", "--host-resolver-rules=MAP * ~NOTFOUND",
           "--hide-scrollbars", "--mute-audio", "--log-level=3", "about:blank"]
    errlog = open(outdir / "chromium-stderr.log", "wb")
    proc = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=errlog, stderr=errlog,
                            preexec_fn=child_fds, close_fds=False, start_new_session=True)
    os.close(to_r); os.close(from_w)
    wpipe = os.fdopen(to_w, "wb", buffering=0)
    inbox = queue.Queue()

    def reader():
        buf = b""
        with os.fdopen(from_r, "rb", buffering=0) as f:
            while True:
                chunk = f.read(1 << 16)
                if not chunk:
                    inbox.put(None); return
                buf += chunk
                while b"\0" in buf:
                    msg, buf = buf.split(b"\0", 1)
                    inbox.put(json.loads(msg))
    threading.Thread(target=reader, daemon=True).start()

    state = {"id": 0, "last_req": time.time(), "loaded": False}
    replies, requests = {}, {}   # requests: url -> [kinds]

    def send(method, params=None, session=None):
        state["id"] += 1
        msg = {"id": state["id"], "method": method, "params": params or {}}
        if session:
            msg["sessionId"] = session
        wpipe.write(json.dumps(msg).encode() + b"\0")
        return state["id"]

    def own(url):
        return urldefrag(url)[0] == page_url

    def note(kind, url):
        state["last_req"] = time.time()
        if not own(url) and not url.startswith(ALLOWED_SCHEMES):
            kinds = requests.setdefault(url, [])
            if kind not in kinds:
                kinds.append(kind)

    def setup_session(s):
        send("Network.enable", {}, s)
        send("Fetch.enable", {"patterns": [{"urlPattern": "*"}]}, s)
        send("Target.setAutoAttach", {"autoAttach": True, "waitForDebuggerOnStart": True,
                                      "flatten": True}, s)

    def on_event(m):
        meth, p, s = m.get("method"), m.get("params", {}), m.get("sessionId")
        if meth == "Fetch.requestPaused":
            url = p["request"]["url"]
            if own(url):
                send("Fetch.continueRequest", {"requestId": p["requestId"]}, s)
            else:
                note("blocked:" + p.get("resourceType", "?"), url)
                send("Fetch.failRequest", {"requestId": p["requestId"],
                                           "errorReason": "BlockedByClient"}, s)
        elif meth == "Network.requestWillBeSent":
            note("request:" + p.get("type", "?"), p["request"]["url"])
        elif meth == "Network.webSocketCreated":
            note("websocket", p["url"])
        elif meth == "Target.attachedToTarget":   # iframes (OOPIF), workers
            cs = p["sessionId"]
            setup_session(cs)
            send("Runtime.runIfWaitingForDebugger", {}, cs)
        elif meth == "Page.javascriptDialogOpening":  # alert()/confirm() would block
            send("Page.handleJavaScriptDialog", {"accept": True}, s)
        elif meth == "Page.loadEventFired":
            state["loaded"] = True

    def pump(until, deadline):
        while not until():
            left = deadline - time.time()
            if left <= 0:
                raise TimeoutError("timeout")
            try:
                m = inbox.get(timeout=min(left, 0.1))
            except queue.Empty:
                continue
            if m is None:
                raise RuntimeError("chromium closed the pipe (crashed?)")
            if "id" in m:
                replies[m["id"]] = m
            else:
                on_event(m)

    def call(method, params=None, session=None):
        i = send(method, params, session)
        pump(lambda: i in replies, time.time() + timeout)
        r = replies.pop(i)
        if "error" in r:
            raise RuntimeError(f"{method}: {r['error']}")
        return r.get("result", {})

    rc, missing, failed, timings = 0, [], [], {}
    try:
        t0 = time.time()
        tid = call("Target.createTarget", {"url": "about:blank"})["targetId"]
        s = call("Target.attachToTarget", {"targetId": tid, "flatten": True})["sessionId"]
        call("Page.enable", {}, s)
        setup_session(s)
        timings["start"] = time.time() - t0
        for n, spec in enumerate(sizes):
            t1 = time.time()
            name, wh = spec.split("=")
            w, h = (int(x) for x in wh.split("x"))
            call("Emulation.setDeviceMetricsOverride", {"width": w, "height": h,
                 "deviceScaleFactor": 1, "mobile": w < 600}, s)
            state["loaded"] = False
            call("Page.navigate", {"url": page_url}, s)
            dl = time.time() + timeout
            pump(lambda: state["loaded"], dl)
            # quiet period: `settle` s without a new request
            state["last_req"] = time.time()
            pump(lambda: time.time() - state["last_req"] > settle, dl)
            call("Runtime.evaluate", {"expression": "new Promise(r=>requestAnimationFrame(()=>requestAnimationFrame(r)))",
                                      "awaitPromise": True}, s)
            if n == 0:
                dom = call("Runtime.evaluate", {"expression": "document.documentElement.outerHTML",
                                                "returnByValue": True}, s)["result"]["value"]
                text = call("Runtime.evaluate", {"expression": "document.body ? document.body.innerText : ''",
                                                 "returnByValue": True}, s)["result"]["value"]
                (outdir / "dom.html").write_text(dom)
                (outdir / "text.txt").write_text(text)
                missing = [e for e in expects if e not in text]
            for js in checks:
                got = call("Runtime.evaluate", {"expression": js, "returnByValue": True}, s)["result"].get("value")
                if got != "ok":
                    failed.append(f"{name}: {got!r} from {js}")
            png = call("Page.captureScreenshot", {"format": "png"}, s)["data"]
            (outdir / f"{name}.png").write_bytes(base64.b64decode(png))
            timings[name] = time.time() - t1
    except Exception as e:
        print(f"ERROR: {e}", file=sys.stderr)
        rc = 2
    finally:
        try:
            send("Browser.close")
            proc.wait(timeout=5)
        except Exception:
            pass
        try:    # our own chromium's process group only (start_new_session above)
            os.killpg(proc.pid, 9)
        except ProcessLookupError:
            pass
        proc.wait()
        shutil.rmtree(profile, ignore_errors=True)

    lines = [f"{u}\t{','.join(k)}" for u, k in requests.items()]
    (outdir / "requests.txt").write_text("".join(l + "\n" for l in lines))
    print("timings: " + " ".join(f"{k}={v:.2f}s" for k, v in timings.items()))
    for l in lines:
        print("REQUEST " + l)
    for e in missing:
        print(f"MISSING TEXT: {e!r}")
    for f in failed:
        print(f"CHECK FAILED: {f}")
    if rc == 0 and (requests or missing or failed):
        rc = 1
    print(f"check_page: {page.name}: {'OK' if rc == 0 else 'FAIL'}: {len(requests)} request(s), {len(missing)} missing text(s), {len(failed)} failed check(s) in {len(sizes)} viewports -> {outdir}")
    return rc


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
