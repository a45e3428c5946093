// The plan stream's socket behind one small interface, so the stream runs on every platform:
// System.Net.WebSockets' ClientWebSocket on desktop, mobile, the Editor and outside Unity (this
// file), and the browser's own WebSocket through Plugins/WebGL/ExoserveWebSocket.jslib in a WebGL
// player (BrowserWebSocket.cs).
using System;
using System.Net.WebSockets;
using System.Text;
using System.Threading;
using System.Threading.Tasks;

namespace Exoserve
{
    /// <summary>One WebSocket that carries one text message out and one back at a time: what
    /// PlanStream needs of a socket. An implementation throws TimeoutException after the given
    /// timeout (the socket is then aborted: IsOpen turns false), OperationCanceledException when
    /// the token fires (aborted too), and ExoserveException for a refusal or a close: StatusCode
    /// is the close code (4401 a wrong key, 4403 an origin not allowed, 1012 the service
    /// stopping), 0 when nothing came back (refused, reset, DNS).</summary>
    public interface IStreamSocket : IDisposable
    {
        /// <summary>Open, and neither closed nor aborted. A close that arrived while no message
        /// was in flight is reported by the next ExchangeAsync (IsOpen is false after it).</summary>
        bool IsOpen { get; }

        /// <param name="uri">ws:// or wss:// URL</param>
        /// <param name="apiKey">the service's key, or null: sent as X-API-Key where the platform
        /// can set headers, else as the `api_key` query parameter (browsers)</param>
        /// <param name="timeout">the limit of the handshake</param>
        /// <param name="cancel">cancels the attempt</param>
        Task ConnectAsync(Uri uri, string apiKey, TimeSpan timeout, CancellationToken cancel);

        /// <summary>Send <paramref name="text"/> as one text message and return the next message's
        /// text.</summary>
        /// <param name="text">the message (JSON)</param>
        /// <param name="timeout">the limit of the whole exchange</param>
        /// <param name="cancel">cancels the exchange (and aborts the socket)</param>
        Task<string> ExchangeAsync(string text, TimeSpan timeout, CancellationToken cancel);
    }

    /// <summary>The socket a PlanStream gets on this platform.</summary>
    internal static class StreamSockets
    {
        internal static IStreamSocket Create()
        {
#if UNITY_WEBGL && !UNITY_EDITOR
            return new BrowserWebSocket();
#else
            return new ClientWebSocketSocket();
#endif
        }
    }

    /// <summary>The `api_key` query parameter for a client that cannot set headers (a browser).
    /// </summary>
    internal static class StreamUris
    {
        internal static Uri WithKey(Uri uri, string apiKey)
        {
            if (apiKey == null) return uri;
            var builder = new UriBuilder(uri);
            var query = "api_key=" + Uri.EscapeDataString(apiKey);
            builder.Query = string.IsNullOrEmpty(builder.Query) || builder.Query == "?"
                ? query
                : builder.Query.TrimStart('?') + "&" + query;
            return builder.Uri;
        }
    }

#if !(UNITY_WEBGL && !UNITY_EDITOR)
    /// <summary>IStreamSocket over System.Net.WebSockets.ClientWebSocket (not in WebGL players,
    /// where it has no network). The key goes as the X-API-Key header.</summary>
    public sealed class ClientWebSocketSocket : IStreamSocket
    {
        readonly ClientWebSocket socket = new ClientWebSocket();
        readonly byte[] buffer = new byte[64 * 1024];
        Uri uri;

        public bool IsOpen { get { return socket.State == WebSocketState.Open; } }

        public async Task ConnectAsync(Uri uri, string apiKey, TimeSpan timeout, CancellationToken cancel)
        {
            this.uri = uri;
            if (apiKey != null) socket.Options.SetRequestHeader("X-API-Key", apiKey);
            using (var limit = CancellationTokenSource.CreateLinkedTokenSource(cancel))
            {
                limit.CancelAfter(timeout);
                try
                {
                    await Bounded(socket.ConnectAsync(uri, limit.Token), limit.Token).ConfigureAwait(Continuations.OnContext);
                }
                catch (OperationCanceledException)
                {
                    if (cancel.IsCancellationRequested) throw;
                    throw new TimeoutException("stream " + uri + ": not open within " + timeout.TotalSeconds + " s");
                }
                catch (WebSocketException e)
                {
                    throw new ExoserveException(StatusOf(e), "stream " + uri + ": " + e.Message);
                }
            }
        }

        /// <summary>Await <paramref name="work"/>, but end at <paramref name="token"/> (the
        /// timeout or a cancellation) even where the socket does not watch it: Mono's
        /// ClientWebSocket (seen with Mono 6.8; Unity's runtime is Mono-based) waits for the
        /// handshake answer of a service that stopped without looking at the token. The socket
        /// is aborted then.</summary>
        async Task Bounded(Task work, CancellationToken token)
        {
            await Bounded(Wrap(work), token).ConfigureAwait(Continuations.OnContext);
        }

        async Task<T> Bounded<T>(Task<T> work, CancellationToken token)
        {
            if (!work.IsCompleted)
            {
                var ended = new TaskCompletionSource<bool>();
                using (token.Register(() => ended.TrySetResult(true)))
                {
                    if (await Task.WhenAny(work, ended.Task).ConfigureAwait(Continuations.OnContext) != work)
                    {
                        try { socket.Abort(); } catch (Exception) { }
                        Observe(work);
                        throw new OperationCanceledException(token);
                    }
                }
            }
            return await work.ConfigureAwait(Continuations.OnContext);
        }

        /// <summary>An abandoned task's failure is read, so it is not reported unobserved.</summary>
        static void Observe(Task work)
        {
            work.ContinueWith(t => t.Exception, TaskContinuationOptions.OnlyOnFaulted);
        }

        static async Task<bool> Wrap(Task work)
        {
            await work.ConfigureAwait(Continuations.OnContext);
            return true;
        }

        static int StatusOf(WebSocketException e)
        {
            var text = e.Message + (e.InnerException == null ? "" : e.InnerException.Message);
            foreach (var code in new[] { 401, 403, 404, 503 })
                if (text.Contains(code.ToString())) return code;
            return 0;
        }

        public async Task<string> ExchangeAsync(string text, TimeSpan timeout, CancellationToken cancel)
        {
            using (var limit = CancellationTokenSource.CreateLinkedTokenSource(cancel))
            {
                limit.CancelAfter(timeout);
                try
                {
                    var bytes = Encoding.UTF8.GetBytes(text);
                    await Bounded(socket.SendAsync(new ArraySegment<byte>(bytes), WebSocketMessageType.Text, true, limit.Token),
                                  limit.Token).ConfigureAwait(Continuations.OnContext);
                    var answer = new StringBuilder();
                    WebSocketReceiveResult result;
                    do
                    {
                        result = await Bounded(socket.ReceiveAsync(new ArraySegment<byte>(buffer), limit.Token), limit.Token)
                            .ConfigureAwait(Continuations.OnContext);
                        if (result.MessageType == WebSocketMessageType.Close)
                            throw new ExoserveException(
                                result.CloseStatus.HasValue ? (int)result.CloseStatus.Value : 1006,
                                "stream closed: " + result.CloseStatusDescription);
                        answer.Append(Encoding.UTF8.GetString(buffer, 0, result.Count));
                    } while (!result.EndOfMessage);
                    return answer.ToString();
                }
                catch (OperationCanceledException)
                {
                    socket.Abort();
                    if (cancel.IsCancellationRequested) throw;
                    throw new TimeoutException("stream: no answer within " + timeout.TotalSeconds + " s");
                }
                catch (WebSocketException e)
                {
                    throw new ExoserveException(0, "stream: " + e.Message);
                }
            }
        }

        /// <summary>Closes without waiting: a close frame is sent if the socket is open, and the
        /// socket is released when that ends (never blocks the caller, e.g. Unity's main thread).
        /// </summary>
        public void Dispose()
        {
            if (socket.State != WebSocketState.Open)
            {
                socket.Dispose();
                return;
            }
            var closing = new CancellationTokenSource(TimeSpan.FromSeconds(1));
            Task close;
            try
            {
                close = socket.CloseOutputAsync(WebSocketCloseStatus.NormalClosure, "bye", closing.Token);
            }
            catch (Exception)
            {
                socket.Dispose();
                closing.Dispose();
                return;
            }
            close.ContinueWith(_ =>
            {
                socket.Dispose();
                closing.Dispose();
            }, TaskScheduler.Default);
        }

        public override string ToString() { return "ClientWebSocket " + uri; }
    }
#endif
}
