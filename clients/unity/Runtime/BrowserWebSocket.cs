// The plan stream in a WebGL player: the browser's own WebSocket, reached through
// Plugins/WebGL/ExoserveWebSocket.jslib ([DllImport("__Internal")]), behind IStreamSocket.
// A browser runs everything on one thread: the jslib calls back (MonoPInvokeCallback) on the
// main thread, from the browser's event loop, and owns the timeouts (WebGL has no C# timers).
#if UNITY_WEBGL && !UNITY_EDITOR
using System;
using System.Collections.Generic;
using System.Runtime.InteropServices;
using System.Text;
using System.Threading;
using System.Threading.Tasks;

namespace Exoserve
{
    /// <summary>IStreamSocket over the browser's WebSocket (WebGL players). A browser cannot set
    /// a WebSocket's headers: the key goes as `?api_key=` (the service takes either, and its log
    /// redacts it; serve over wss:// when the page is https). The page's origin must be allowed
    /// by the service (EXOSERVE_CORS_ORIGINS): else the stream closes with 4403.</summary>
    public sealed class BrowserWebSocket : IStreamSocket
    {
        /// <summary>The close code the jslib reports when its timer ran out first.</summary>
        public const int TimeoutCode = -1;

        internal delegate void OpenCallback(int id);
        internal delegate void TextCallback(int id, IntPtr utf8, int length);
        internal delegate void CloseCallback(int id, int code, IntPtr utf8, int length);

        [DllImport("__Internal")]
        static extern void ExoserveWsInit(OpenCallback onOpen, TextCallback onMessage, CloseCallback onClose);

        [DllImport("__Internal")]
        static extern int ExoserveWsConnect(string url, int timeoutMs);

        [DllImport("__Internal")]
        static extern int ExoserveWsSend(int id, string text, int timeoutMs);

        [DllImport("__Internal")]
        static extern void ExoserveWsClose(int id, int code, string reason);

        // Kept in static fields: the jslib holds them as function pointers for the player's life.
        static readonly OpenCallback OpenHook = OnOpen;
        static readonly TextCallback MessageHook = OnMessage;
        static readonly CloseCallback CloseHook = OnClose;
        static readonly object Gate = new object();
        static readonly Dictionary<int, BrowserWebSocket> Live = new Dictionary<int, BrowserWebSocket>();
        static bool initialised;

        int id;
        Uri uri;
        bool opened;
        bool ended;              // aborted, disposed, or its close reported
        int? closeCode;          // a close that came while no message was in flight
        string closeReason;
        TimeSpan connectTimeout;
        TimeSpan exchangeTimeout;
        TaskCompletionSource<bool> connecting;
        TaskCompletionSource<string> exchanging;

        /// <summary>Sockets that the jslib may still call back about (for tests and leaks).
        /// </summary>
        public static int LiveCount { get { lock (Gate) return Live.Count; } }

        public bool IsOpen { get { lock (Gate) return opened && !ended; } }

        public Task ConnectAsync(Uri uri, string apiKey, TimeSpan timeout, CancellationToken cancel)
        {
            cancel.ThrowIfCancellationRequested();
            this.uri = StreamUris.WithKey(uri, apiKey);
            var done = new TaskCompletionSource<bool>();
            lock (Gate)
            {
                if (connecting != null) throw new InvalidOperationException("ConnectAsync was called already");
                if (!initialised)
                {
                    ExoserveWsInit(OpenHook, MessageHook, CloseHook);
                    initialised = true;
                }
                connecting = done;
                connectTimeout = timeout;
                id = ExoserveWsConnect(this.uri.AbsoluteUri, Milliseconds(timeout));
                Live[id] = this;
            }
            return Await(done.Task, cancel);
        }

        public Task<string> ExchangeAsync(string text, TimeSpan timeout, CancellationToken cancel)
        {
            if (text == null) throw new ArgumentNullException("text");
            cancel.ThrowIfCancellationRequested();
            var done = new TaskCompletionSource<string>();
            lock (Gate)
            {
                if (exchanging != null) throw new InvalidOperationException("one message at a time on the stream");
                if (closeCode.HasValue)
                {
                    End();
                    return Failed<string>(new ExoserveException(closeCode.Value, "stream closed: " + closeReason));
                }
                if (!opened || ended)
                    return Failed<string>(new ExoserveException(0, "stream " + Redacted() + ": not open"));
                exchanging = done;
                exchangeTimeout = timeout;
                if (ExoserveWsSend(id, text, Milliseconds(timeout)) != 0)
                {
                    exchanging = null;
                    End();
                    return Failed<string>(new ExoserveException(0, "stream " + Redacted()
                                                                   + ": the browser's WebSocket is not open"));
                }
            }
            return Await(done.Task, cancel);
        }

        /// <summary>A task that failed with <paramref name="e"/> (as an async method's would).
        /// </summary>
        static Task<T> Failed<T>(Exception e)
        {
            var t = new TaskCompletionSource<T>();
            t.SetException(e);
            return t.Task;
        }

        /// <summary>The task, ended by <paramref name="cancel"/> too (the socket is closed then).
        /// </summary>
        async Task<T> Await<T>(Task<T> work, CancellationToken cancel)
        {
            if (!cancel.CanBeCanceled) return await work.ConfigureAwait(Continuations.OnContext);
            using (cancel.Register(() => Cancel(cancel)))
                return await work.ConfigureAwait(Continuations.OnContext);
        }

        void Cancel(CancellationToken cancel)
        {
            TaskCompletionSource<bool> c;
            TaskCompletionSource<string> x;
            lock (Gate)
            {
                c = connecting;
                x = exchanging;
                exchanging = null;
                End();
            }
            if (c != null) c.TrySetCanceled();
            if (x != null) x.TrySetCanceled();
        }

        /// <summary>Close the browser's socket (no callback comes after). Under the gate.</summary>
        void End()
        {
            if (ended) return;
            ended = true;
            if (Live.Remove(id)) ExoserveWsClose(id, 1000, "bye");
        }

        static BrowserWebSocket Find(int id)
        {
            BrowserWebSocket s;
            return Live.TryGetValue(id, out s) ? s : null;
        }

        [AOT.MonoPInvokeCallback(typeof(OpenCallback))]
        static void OnOpen(int id)
        {
            TaskCompletionSource<bool> done = null;
            lock (Gate)
            {
                var s = Find(id);
                if (s == null || s.ended) return;
                s.opened = true;
                done = s.connecting;
            }
            if (done != null) done.TrySetResult(true);
        }

        [AOT.MonoPInvokeCallback(typeof(TextCallback))]
        static void OnMessage(int id, IntPtr utf8, int length)
        {
            string text;
            TaskCompletionSource<string> done;
            try
            {
                text = Text(utf8, length);
            }
            catch (Exception)
            {
                return;  // never throw into the browser
            }
            lock (Gate)
            {
                var s = Find(id);
                if (s == null || s.ended) return;
                done = s.exchanging;
                s.exchanging = null;  // an answer nobody asked for is dropped
            }
            if (done != null) done.TrySetResult(text);
        }

        [AOT.MonoPInvokeCallback(typeof(CloseCallback))]
        static void OnClose(int id, int code, IntPtr utf8, int length)
        {
            string reason;
            try
            {
                reason = Text(utf8, length);
            }
            catch (Exception)
            {
                reason = "";
            }
            TaskCompletionSource<bool> connect = null;
            TaskCompletionSource<string> exchange = null;
            Exception error = null;
            lock (Gate)
            {
                var s = Find(id);
                if (s == null) return;
                Live.Remove(id);
                if (s.ended) return;
                if (!s.opened)
                {
                    s.ended = true;
                    connect = s.connecting;
                    error = code == TimeoutCode
                        ? new TimeoutException("stream " + s.Redacted() + ": not open within " + s.connectTimeout.TotalSeconds + " s")
                        : (Exception)new ExoserveException(code == 1006 ? 0 : code,
                                                           "stream " + s.Redacted() + ": closed before it opened (code " + code
                                                           + (reason.Length > 0 ? ", " + reason : "") + ")");
                }
                else if (s.exchanging != null)
                {
                    s.ended = true;
                    exchange = s.exchanging;
                    s.exchanging = null;
                    error = code == TimeoutCode
                        ? new TimeoutException("stream: no answer within " + s.exchangeTimeout.TotalSeconds + " s")
                        : (Exception)new ExoserveException(code, "stream closed: " + reason);
                }
                else
                {
                    // Idle: the next exchange reports it (as ClientWebSocket's next receive does).
                    s.closeCode = code;
                    s.closeReason = reason;
                }
            }
            if (connect != null) connect.TrySetException(error);
            if (exchange != null) exchange.TrySetException(error);
        }

        static string Text(IntPtr utf8, int length)
        {
            if (utf8 == IntPtr.Zero || length <= 0) return "";
            var bytes = new byte[length];
            Marshal.Copy(utf8, bytes, 0, length);
            return Encoding.UTF8.GetString(bytes);
        }

        static int Milliseconds(TimeSpan t)
        {
            double ms = Math.Ceiling(t.TotalMilliseconds);
            return ms >= int.MaxValue ? int.MaxValue : ms < 1 ? 1 : (int)ms;
        }

        /// <summary>The URL without its key, for messages.</summary>
        string Redacted()
        {
            if (uri == null) return "(not connected)";
            return uri.GetLeftPart(UriPartial.Path);
        }

        /// <summary>Closes at once (a close frame, code 1000); whatever waits is cancelled.</summary>
        public void Dispose()
        {
            Cancel(CancellationToken.None);
        }

        public override string ToString() { return "browser WebSocket " + Redacted(); }
    }
}
#endif
