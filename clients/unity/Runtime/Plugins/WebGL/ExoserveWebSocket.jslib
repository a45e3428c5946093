// The browser's WebSocket for the plan stream in a WebGL player: the JavaScript half of
// Runtime/BrowserWebSocket.cs (its [DllImport("__Internal")] functions). One text message out,
// one back, per socket at a time; the C# side matches socket ids to its objects.
//
// Callbacks into C# (function pointers given once by ExoserveWsInit, called through
// makeDynCall):
//   onOpen(id)                       the socket opened
//   onMessage(id, utf8, length)      a text message: `length` bytes of UTF-8 at `utf8`
//   onClose(id, code, utf8, length)  it closed: the close code (4401 a wrong key, 4403 an origin
//                                    not allowed, 1006 nothing came back, 1012 the service
//                                    stopping) and its reason; code -1: the timeout given to
//                                    ExoserveWsConnect or ExoserveWsSend passed first (this side
//                                    closed the socket)
// The text buffers are this library's: valid during the callback only (freed after it).
// WebGL players have no working C# timers, so the timeouts run here, on the browser's clock.
// After ExoserveWsClose (or a reported close) no callback names that id again.
var ExoserveWebSocketLibrary = {
  $ExoserveWs: {
    sockets: {},
    next: 1,
    onOpen: 0,
    onMessage: 0,
    onClose: 0,
    TIMEOUT: -1,

    // Call `cb(id, [code,] utf8, length)` with `text` as UTF-8 in a buffer freed afterwards.
    withText: function (text, call) {
      var length = lengthBytesUTF8(text);
      var buffer = _malloc(length + 1);
      stringToUTF8(text, buffer, length + 1);
      try {
        call(buffer, length);
      } finally {
        _free(buffer);
      }
    },

    // Report the end of socket `id` once, and forget it.
    end: function (id, code, reason) {
      var s = ExoserveWs.sockets[id];
      if (!s) return;
      delete ExoserveWs.sockets[id];
      if (s.timer) clearTimeout(s.timer);
      s.timer = 0;
      var cb = ExoserveWs.onClose;
      ExoserveWs.withText(reason, function (buffer, length) {
        {{{ makeDynCall('viiii', 'cb') }}}(id, code, buffer, length);
      });
    },

    // Arm socket `id`'s timer: past `ms`, report code -1 and close the socket.
    arm: function (id, ms, what) {
      var s = ExoserveWs.sockets[id];
      if (s.timer) clearTimeout(s.timer);
      s.timer = setTimeout(function () {
        s.timer = 0;
        ExoserveWs.end(id, ExoserveWs.TIMEOUT, what + " within " + ms + " ms");
        try { s.ws.close(1000, "timeout"); } catch (e) {}
      }, ms);
    }
  },

  ExoserveWsInit: function (onOpen, onMessage, onClose) {
    ExoserveWs.onOpen = onOpen;
    ExoserveWs.onMessage = onMessage;
    ExoserveWs.onClose = onClose;
  },

  // Open a WebSocket to `url` (ws:// or wss://; the key, if any, in its query): returns the
  // socket's id (> 0). Every outcome comes back through the callbacks, never from this call.
  ExoserveWsConnect: function (url, timeoutMs) {
    var id = ExoserveWs.next++;
    var target = UTF8ToString(url);
    var s = { ws: null, timer: 0 };
    ExoserveWs.sockets[id] = s;
    try {
      s.ws = new WebSocket(target);
    } catch (e) {  // a malformed URL, a port the browser blocks
      setTimeout(function () { ExoserveWs.end(id, 1006, "the browser refused " + target + ": " + e.message); }, 0);
      return id;
    }
    ExoserveWs.arm(id, timeoutMs, "not open");
    s.ws.onopen = function () {
      if (ExoserveWs.sockets[id] !== s) return;
      if (s.timer) clearTimeout(s.timer);
      s.timer = 0;
      var cb = ExoserveWs.onOpen;
      {{{ makeDynCall('vi', 'cb') }}}(id);
    };
    s.ws.onmessage = function (event) {
      if (ExoserveWs.sockets[id] !== s || typeof event.data !== "string") return;
      if (s.timer) clearTimeout(s.timer);
      s.timer = 0;
      var cb = ExoserveWs.onMessage;
      ExoserveWs.withText(event.data, function (buffer, length) {
        {{{ makeDynCall('viii', 'cb') }}}(id, buffer, length);
      });
    };
    s.ws.onclose = function (event) {
      if (ExoserveWs.sockets[id] !== s) return;
      ExoserveWs.end(id, event.code, event.reason || "");
    };
    return id;
  },

  // Send `text` on socket `id` and give its answer `timeoutMs`: 0 when sent, 1 when the socket
  // is not open (closed, unknown, or still connecting).
  ExoserveWsSend: function (id, text, timeoutMs) {
    var s = ExoserveWs.sockets[id];
    if (!s || !s.ws || s.ws.readyState !== 1) return 1;
    s.ws.send(UTF8ToString(text));
    ExoserveWs.arm(id, timeoutMs, "no answer");
    return 0;
  },

  // Close socket `id` (code 1000 or 3000-4999) without a callback.
  ExoserveWsClose: function (id, code, reason) {
    var s = ExoserveWs.sockets[id];
    if (!s) return;
    delete ExoserveWs.sockets[id];
    if (s.timer) clearTimeout(s.timer);
    try { if (s.ws) s.ws.close(code, UTF8ToString(reason)); } catch (e) {}
  }
};

autoAddDeps(ExoserveWebSocketLibrary, "$ExoserveWs");
mergeInto(LibraryManager.library, ExoserveWebSocketLibrary);
