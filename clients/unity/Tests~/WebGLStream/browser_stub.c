/* A stand-in for the browser under Plugins/WebGL/ExoserveWebSocket.jslib, so that
 * Runtime/BrowserWebSocket.cs runs under Mono with its real [DllImport("__Internal")] calls and
 * its real callbacks through function pointers (tests/test_unity_webgl.py builds this as a shared
 * library and LD_PRELOADs it: Mono resolves "__Internal" in the process).
 *
 * It is the jslib's four functions with no network: what the C# side asks (connect, send,
 * close) is queued as text for the checks to read (StubNextAction), and the checks play the
 * browser's events (StubOpen, StubMessage, StubClose), which call the C# callbacks as the
 * jslib does: UTF-8 text in a buffer of this side's that is overwritten and freed as soon as the
 * callback returns (so the C# side must copy it within the callback). It is not our code's
 * stand-in: the C# side under test is the package's. */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

typedef void (*open_cb)(int id);
typedef void (*text_cb)(int id, const char *utf8, int length);
typedef void (*close_cb)(int id, int code, const char *utf8, int length);

static open_cb on_open;
static text_cb on_message;
static close_cb on_close;
static int init_calls;
static int next_id = 1;
static int live_buffers;

enum { MAX_SOCKETS = 256 };
enum { NONE, CONNECTING, OPEN, CLOSED };
static int state[MAX_SOCKETS];

struct action {
    char *text;
    struct action *next;
};
static struct action *head, *tail;

static void queue(const char *kind, int id, int number, const char *text) {
    size_t n = strlen(kind) + strlen(text) + 32;
    struct action *a = malloc(sizeof *a);
    a->text = malloc(n);
    snprintf(a->text, n, "%s %d %d %s", kind, id, number, text);
    a->next = NULL;
    if (tail) tail->next = a; else head = a;
    tail = a;
}

/* The jslib's functions, as the C# side calls them. */
void ExoserveWsInit(open_cb o, text_cb m, close_cb c) {
    on_open = o;
    on_message = m;
    on_close = c;
    init_calls++;
}

int ExoserveWsConnect(const char *url, int timeout_ms) {
    int id = next_id++;
    if (id < MAX_SOCKETS) state[id] = CONNECTING;
    queue("connect", id, timeout_ms, url);
    return id;
}

int ExoserveWsSend(int id, const char *text, int timeout_ms) {
    if (id <= 0 || id >= MAX_SOCKETS || state[id] != OPEN) return 1;
    queue("send", id, timeout_ms, text);
    return 0;
}

void ExoserveWsClose(int id, int code, const char *reason) {
    if (id <= 0 || id >= MAX_SOCKETS || state[id] == NONE || state[id] == CLOSED) return;
    state[id] = CLOSED;
    queue("close", id, code, reason);
}

/* The checks' side. */
char *StubNextAction(void) {  /* the oldest queued action, or NULL; release with StubRelease */
    struct action *a = head;
    char *text;
    if (!a) return NULL;
    head = a->next;
    if (!head) tail = NULL;
    text = a->text;
    free(a);
    return text;
}

void StubRelease(char *text) { free(text); }

static char *buffer(const char *text, int *length) {
    *length = (int)strlen(text);
    char *b = malloc((size_t)*length + 1);
    memcpy(b, text, (size_t)*length + 1);
    live_buffers++;
    return b;
}

static void drop(char *b, int length) {
    memset(b, '#', (size_t)length);  /* what a C# side that kept the pointer would read */
    free(b);
    live_buffers--;
}

void StubOpen(int id) {
    if (id > 0 && id < MAX_SOCKETS && state[id] == CONNECTING) state[id] = OPEN;
    on_open(id);
}

void StubMessage(int id, const char *text) {
    int length;
    char *b = buffer(text, &length);
    on_message(id, b, length);
    drop(b, length);
}

void StubClose(int id, int code, const char *reason) {
    int length;
    char *b = buffer(reason, &length);
    if (id > 0 && id < MAX_SOCKETS) state[id] = CLOSED;
    on_close(id, code, b, length);
    drop(b, length);
}

int StubInitCalls(void) { return init_calls; }
int StubLiveBuffers(void) { return live_buffers; }
