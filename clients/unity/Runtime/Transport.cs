// HTTP behind a small interface, so one client runs on every platform: UnityWebRequest inside
// Unity (UnityWebRequestTransport.cs, WebGL included), HttpClient elsewhere (this file).
using System;
using System.Collections.Generic;
using System.Threading;
using System.Threading.Tasks;

namespace Exoserve
{
    /// <summary>What came back: the HTTP status and the body's text (JSON).</summary>
    public struct HttpAnswer
    {
        public readonly int StatusCode;
        public readonly string Text;

        public HttpAnswer(int statusCode, string text)
        {
            StatusCode = statusCode;
            Text = text;
        }
    }

    /// <summary>One HTTP exchange. An implementation completes with the answer whatever its
    /// status code; it throws TimeoutException after <paramref name="timeout"/>,
    /// OperationCanceledException when <paramref name="cancel"/> fires, and
    /// ExoserveException with status 0 when nothing came back (refused, reset, DNS).</summary>
    public interface IHttpTransport : IDisposable
    {
        /// <param name="method">GET or POST</param>
        /// <param name="url">absolute URL</param>
        /// <param name="jsonBody">the request body, or null</param>
        /// <param name="headers">extra headers (X-API-Key), or null</param>
        /// <param name="timeout">the whole exchange's limit</param>
        /// <param name="cancel">cancels the exchange</param>
        Task<HttpAnswer> SendAsync(string method, string url, string jsonBody,
                                   IDictionary<string, string> headers, TimeSpan timeout,
                                   CancellationToken cancel);
    }

    /// <summary>Where the package's awaits continue. A WebGL player has one thread and no
    /// working thread pool, so there they continue on Unity's main thread (its
    /// SynchronizationContext); elsewhere on the thread pool, so that reading a large answer
    /// never runs inside a frame.</summary>
    internal static class Continuations
    {
#if UNITY_WEBGL && !UNITY_EDITOR
        internal const bool OnContext = true;
#else
        internal const bool OnContext = false;
#endif
    }

    /// <summary>What a transport's failure means, in words that say what to do.</summary>
    internal static class TransportErrors
    {
        /// <summary>What to do when Unity refuses a plain http:// URL.</summary>
        internal const string InsecureHttpHint =
            "Unity 2022.1 and newer refuse plain http:// by default. To reach the service on a LAN host, set "
            + "Edit > Project Settings > Player > Other Settings > Allow downloads over HTTP to 'Always allowed' "
            + "(PlayerSettings.insecureHttpOption = InsecureHttpOption.AlwaysAllowed; 'Allowed in development "
            + "builds' covers development builds only), or serve the service over https.";

        /// <summary>The error text, with what to do appended when it is Unity's "Insecure
        /// connection not allowed".</summary>
        internal static string Explain(string error)
        {
            if (error != null && error.IndexOf("Insecure connection", StringComparison.OrdinalIgnoreCase) >= 0)
                return error + ". " + InsecureHttpHint;
            return error;
        }
    }

#if !(UNITY_WEBGL && !UNITY_EDITOR)
    /// <summary>IHttpTransport over System.Net.Http.HttpClient: the console harness, servers and
    /// desktop players. Not in WebGL builds, where HttpClient has no network.</summary>
    public sealed class HttpClientTransport : IHttpTransport
    {
        readonly System.Net.Http.HttpClient http;

        public HttpClientTransport()
        {
            // Timeouts are per call (below), not the HttpClient's one.
            http = new System.Net.Http.HttpClient { Timeout = System.Threading.Timeout.InfiniteTimeSpan };
        }

        public async Task<HttpAnswer> SendAsync(string method, string url, string jsonBody,
                                                IDictionary<string, string> headers, TimeSpan timeout,
                                                CancellationToken cancel)
        {
            var message = new System.Net.Http.HttpRequestMessage(new System.Net.Http.HttpMethod(method), url);
            if (jsonBody != null)
                message.Content = new System.Net.Http.StringContent(jsonBody, System.Text.Encoding.UTF8,
                                                                    "application/json");
            if (headers != null)
                foreach (var h in headers) message.Headers.TryAddWithoutValidation(h.Key, h.Value);
            using (var limit = CancellationTokenSource.CreateLinkedTokenSource(cancel))
            {
                limit.CancelAfter(timeout);
                try
                {
                    using (var response = await http.SendAsync(message, limit.Token).ConfigureAwait(false))
                    {
                        var text = await response.Content.ReadAsStringAsync().ConfigureAwait(false);
                        return new HttpAnswer((int)response.StatusCode, text);
                    }
                }
                catch (OperationCanceledException)
                {
                    if (cancel.IsCancellationRequested) throw;
                    throw new TimeoutException(method + " " + url + ": no answer within " + timeout.TotalSeconds + " s");
                }
                catch (System.Net.Http.HttpRequestException e)
                {
                    throw new ExoserveException(0, method + " " + url + ": " + (e.InnerException ?? e).Message);
                }
                catch (System.IO.IOException e)
                {
                    throw new ExoserveException(0, method + " " + url + ": " + e.Message);
                }
                finally { message.Dispose(); }
            }
        }

        public void Dispose() { http.Dispose(); }
    }
#endif
}
